"""``pepper-pomdp init secured``: a whole topology with access control, from the shipped zenoh files.

A router configuration, the service's and each robot bridge's configurations
(TOML, and the zenoh client file each names), a watcher's zenoh file, and the
credentials: random passwords (``acl``) or a test CA and certificates made on
the spot with openssl (``mtls``, by the shipped ``make-test-ca.sh``).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import secrets
import shutil
import subprocess
from pathlib import Path

from pepper_pomdp.cli.init_files import check_free, check_loads, write_file
from pepper_pomdp.cli.init_templates import bracketed, bridge_toml, check_robot, service_toml
from pepper_pomdp.errors import ConfigError

__all__ = ["secured_command"]


def _is_loopback(host: str) -> bool:
    from pepper_pomdp.runtime.access import is_loopback

    return is_loopback(host)


def _template(name: str) -> str:
    from pepper_pomdp.deploy import ZENOH

    return (ZENOH / name).read_text(encoding="utf-8")


def _body(text: str) -> str:
    """A shipped zenoh file without its leading comment block (replaced by a header of our own)."""
    lines = text.splitlines(keepends=True)
    start = next(i for i, line in enumerate(lines) if not line.lstrip().startswith("//"))
    return "".join(lines[start:])


def _header(*lines: str) -> str:
    return "".join(f"// {line}\n" if line else "//\n" for line in lines)


def _per_robot(text: str, robots: list[str]) -> str:
    """The router's access control with r1's rules, subject and policy copied for each robot (r2's dropped)."""
    out: list[str] = []
    for line in text.splitlines(keepends=True):
        stripped = line.lstrip()
        about_r2 = re.search(r"\br2\b", line) is not None
        entry = stripped.startswith("{ id:")
        if (entry or stripped.startswith("// --- the bridge of robot")) and about_r2:
            continue
        if (entry or stripped.startswith("// --- the bridge of robot")) and re.search(r"\br1\b", line):
            out.extend(re.sub(r"\br1\b", robot, line) for robot in robots)
            continue
        out.append(line)
    return "".join(out)


def secured_command(args: argparse.Namespace) -> int:
    """``init secured DIR``: write every file of the topology, read each back, say what to run."""
    for robot in args.robots:
        check_robot(robot)
    robots = list(dict.fromkeys(args.robots))
    folder = Path(args.dir)
    prefix = Path(args.prefix) if args.prefix else folder.resolve()
    if not prefix.is_absolute():
        raise ConfigError(f"--prefix {args.prefix}: an absolute path, where the files will be on the hosts")
    host = args.router_host.strip("[]")
    local = _is_loopback(host)
    scheme = "tls" if args.auth == "mtls" else "tcp"
    # On one machine the router listens on loopback only; for other hosts on every interface.
    listen = f"{scheme}/127.0.0.1:{args.port}" if local else f"{scheme}/0.0.0.0:{args.port}"
    connect = f"{scheme}/{bracketed(host)}:{args.port}"

    files: dict[str, str] = {}
    secret: set[str] = set()
    roles = {
        "service": "pepper-service",
        "watch": "pepper-watch",
        **{f"bridge-{r}": f"pepper-bridge-{r}" for r in robots},
    }
    where = (
        "on this machine only (loopback)"
        if local
        else f"on EVERY INTERFACE of its host, reached by the clients as {host}"
    )
    if args.auth == "acl":
        passwords = {user: secrets.token_hex(24) for user in roles.values()}
        files["credentials.txt"] = "".join(f"{user}:{pw}\n" for user, pw in passwords.items())
        secret.add("credentials.txt")
        router = _body(_template("router-acl.json5"))
        router = router.replace("/etc/pepper-pomdp/zenoh/credentials.txt", str(prefix / "credentials.txt"))
        files["router.json5"] = _header(
            "A zenoh router with user names, passwords and access control (written by pepper-pomdp init",
            "from router-acl.json5, whose comments say who may do what).",
            f"It listens {where}.",
            f"Run it: pepper-pomdp router --config {prefix / 'router.json5'}",
            f"The passwords are in {prefix / 'credentials.txt'} (one user:password a line, no comments).",
        ) + _per_robot(router, robots).replace('"tcp/0.0.0.0:7447"', json.dumps(listen))
        for role, user in roles.items():
            shipped = "service-client-acl.json5" if role == "service" else "bridge-client-acl.json5"
            body = _body(_template(shipped)).replace('"tcp/zenoh-router:7447"', json.dumps(connect))
            body = re.sub(r'user: "[^"]*"', f"user: {json.dumps(user)}", body)
            body = re.sub(r'password: "[^"]*"', f"password: {json.dumps(passwords[user])}", body)
            files[f"{role}-zenoh.json5"] = (
                _header(
                    f"{_what(role)} as a zenoh client of router.json5, user {user} (written by pepper-pomdp init",
                    f"from {shipped}). It holds a password: keep it readable by its program only.",
                )
                + body
            )
            secret.add(f"{role}-zenoh.json5")
    else:
        tls = prefix / "tls"
        _make_certificates(folder / "tls", robots, host, args.force)
        router = _body(_template("router-mtls.json5")).replace("/etc/pepper-pomdp/tls/", f"{tls}/")
        files["router.json5"] = _header(
            "A zenoh router with mutual TLS and access control (written by pepper-pomdp init from",
            "router-mtls.json5, whose comments say who may do what); certificates and keys in tls/,",
            "a test CA made by make-test-ca.sh: for trying, not for a robot in use.",
            f"It listens {where}.",
            f"Run it: pepper-pomdp router --config {prefix / 'router.json5'}",
        ) + _per_robot(router, robots).replace('"tls/0.0.0.0:7447"', json.dumps(listen))
        for role, cn in roles.items():
            shipped = "service-client-mtls.json5" if role == "service" else "bridge-client-mtls.json5"
            body = _body(_template(shipped)).replace('"tls/zenoh-router:7447"', json.dumps(connect))
            body = body.replace("/etc/pepper-pomdp/tls/", f"{tls}/")
            body = re.sub(r"/run/credentials/[^/\"]+/", f"{tls}/", body)
            body = re.sub(r"pepper-(service|bridge-r1)\b", cn, body)
            files[f"{role}-zenoh.json5"] = (
                _header(
                    f"{_what(role)} as a zenoh client of router.json5, certificate CN {cn} (written by",
                    f"pepper-pomdp init from {shipped}); the key is {tls / (cn + '.key')}.",
                )
                + body
            )
    files["service.toml"] = service_toml(
        "[zenoh]\n# The zenoh client file beside this one (its router, and this service's credentials).\n"
        'config = "service-zenoh.json5"\n'
    )
    for robot in robots:
        files[f"bridge-{robot}.toml"] = bridge_toml(
            robot,
            "tcp://127.0.0.1:9559",
            f"[zenoh]\n# The zenoh client file beside this one (its router, and this bridge's credentials).\n"
            f'config = "bridge-{robot}-zenoh.json5"\n',
        )

    paths = [folder / name for name in files]
    check_free(paths, args.force)
    folder.mkdir(parents=True, exist_ok=True)
    for name, text in files.items():
        write_file(folder / name, text, private=name in secret)
    for path in paths:
        check_loads(path)
    _say_what_to_run(folder, prefix, robots, host, local)
    return 0


def _what(role: str) -> str:
    if role == "service":
        return "The dialogue service (pepper-pomdp serve)"
    if role == "watch":
        return "A watcher (pepper-pomdp watch, view: read-only)"
    return f"The NAOqi bridge of robot {role.removeprefix('bridge-')} (pepper-bridge)"


def _make_certificates(tls: Path, robots: list[str], host: str, force: bool) -> None:
    """A test CA and certificates in ``tls``, by the shipped make-test-ca.sh (openssl)."""
    from pepper_pomdp.deploy import DEPLOY

    if shutil.which("openssl") is None:
        raise ConfigError(
            "openssl is not installed, and it makes the test certificates (apt-get install openssl); or use --auth acl"
        )
    if shutil.which("bash") is None:
        raise ConfigError("bash is not installed, and it runs make-test-ca.sh, which makes the test certificates")
    if (tls / "ca.key").exists() and not force:
        raise ConfigError(f"{tls / 'ca.key'} exists: keeping it and the certificates (--force makes new ones)")
    if force and tls.exists():
        for file in list(tls.glob("*.pem")) + list(tls.glob("*.key")) + list(tls.glob("*.srl")):
            file.unlink()
    import ipaddress

    try:
        ipaddress.ip_address(host)
        san = f"IP:{host}"
    except ValueError:
        san = f"DNS:{host}"
    env = {**os.environ, "ROUTER_SANS": "" if _is_loopback(host) else san}
    made = subprocess.run(
        ["bash", str(DEPLOY / "make-test-ca.sh"), str(tls), *robots],
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    if made.returncode != 0:
        reason = (made.stderr.strip().splitlines() or ["no reason given"])[-1]
        raise ConfigError(f"make-test-ca.sh could not make the test certificates: {reason}")


def _say_what_to_run(folder: Path, prefix: Path, robots: list[str], host: str, local: bool) -> None:
    shown = prefix if prefix != folder.resolve() else folder
    print(f"wrote a secured topology in {folder}:")
    for path in sorted(folder.iterdir()):
        print(f"  {path.name}{'/' if path.is_dir() else ''}")
    where = "on this machine" if local else f"on {host} (the router), the service's and each bridge's host"
    if not local:
        print(f"copy them to {prefix} {where}; then run:")
    else:
        print("run, each in its own terminal (or as systemd units):")
    print(f"  pepper-pomdp router --config {shown / 'router.json5'}")
    print(f"  pepper-pomdp serve --config {shown / 'service.toml'}")
    for robot in robots:
        print(f"  pepper-bridge --config {shown / f'bridge-{robot}.toml'}")
    print(f"  pepper-pomdp watch --zenoh-config {shown / 'watch-zenoh.json5'}")
