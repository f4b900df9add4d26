"""``pepper-pomdp init``: commented configurations to start from, each loading as written.

    pepper-pomdp init service [-o service.toml] [--router HOST[:PORT]]
    pepper-pomdp init bridge  [-o bridge.toml]  [--router HOST[:PORT]] [--robot r1] [--robot-url URL]
    pepper-pomdp init robot   [-o robot.json]   [--url tcp://127.0.0.1:9559]
    pepper-pomdp init secured DIR [--auth acl|mtls] [--router-host HOST] [--robots r1 r2 ...]

``secured`` writes a whole topology: a router configuration, the service's and
each robot bridge's configurations (TOML, and the zenoh client file each
names), a watcher's zenoh file, and the credentials: random passwords
(``acl``) or a test CA and certificates made on the spot with openssl
(``mtls``, by the shipped ``make-test-ca.sh``). The zenoh files are the
shipped ones of ``deploy/zenoh/`` with their endpoints, passwords and file
paths filled in; every path they name is absolute (``--prefix``: where the
files will be on the hosts, by default where they are written).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import secrets
import shutil
import subprocess
import sys
from collections.abc import Iterable
from pathlib import Path

from pepper_pomdp.errors import ConfigError

__all__ = ["add_commands"]

DEFAULT_PORT = 7447
ROBOT_ID = re.compile(r"^[A-Za-z0-9_-]+$")


# --- the command line ---------------------------------------------------------------------------


def add_commands(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "init",
        help="write commented configurations: service, bridge, robot side, or a secured topology",
        description="Write a commented configuration to start from: the service's (service.toml), the "
        "bridge's (bridge.toml), the robot side's (robot.json), or a secured topology (a router, the "
        "service, the bridges and a watcher, with passwords or test certificates made here). Each file "
        "loads as written. For one machine by default; --router / --router-host name another host. "
        "Existing files are kept unless --force.",
    )
    kinds = p.add_subparsers(dest="kind", required=True, metavar="KIND")

    def common(q: argparse.ArgumentParser, default: str) -> None:
        q.add_argument(
            "-o",
            "--output",
            default=default,
            metavar="FILE",
            help=f"where to write it (default {default}; - for stdout)",
        )
        q.add_argument("--force", action="store_true", help="overwrite an existing file")
        q.set_defaults(handler=init_command)

    q = kinds.add_parser(
        "service",
        help="the dialogue service's configuration (pepper-pomdp serve --config)",
        description="A commented service.toml: robots served, model and policy, what the "
        "robots hear and do, zenoh and logs. One machine (a zenoh peer on "
        "tcp/127.0.0.1:7447) unless --router names a router.",
    )
    common(q, "service.toml")
    q.add_argument("--router", metavar="HOST[:PORT]", help="be a zenoh client of the router there")

    q = kinds.add_parser(
        "bridge",
        help="the NAOqi bridge's configuration (pepper-bridge --config)",
        description="A commented bridge.toml: the robot, what commands may make it do, "
        "zenoh and logs. One machine (connects to the service's peer on tcp/127.0.0.1:7447) "
        "unless --router names a router.",
    )
    common(q, "bridge.toml")
    q.add_argument("--router", metavar="HOST[:PORT]", help="be a zenoh client of the router there")
    q.add_argument("--robot", default="r1", help="the robot's id on the bus (default r1)")
    q.add_argument(
        "--robot-url",
        default="tcp://127.0.0.1:9559",
        help="NAOqi's address (default tcp://127.0.0.1:9559, where virtual-pepper listens)",
    )

    q = kinds.add_parser(
        "robot",
        help="the robot side's settings (python -m bridge_naoqi.robot --config)",
        description="The robot side's settings as JSON (which has no comments: the "
        "settings are described by python -m bridge_naoqi.robot --help, and each "
        "written here is one that is commonly changed).",
    )
    common(q, "robot.json")
    q.add_argument("--url", default="tcp://127.0.0.1:9559", help="NAOqi's address, as seen from the robot")

    q = kinds.add_parser(
        "secured",
        help="a router with passwords or mutual TLS, and the service's, bridges' and a watcher's files",
        description="A secured topology in DIR: router.json5 (access control; passwords or mutual TLS), "
        "service.toml and service-zenoh.json5, bridge-ROBOT.toml and bridge-ROBOT-zenoh.json5 per robot, "
        "watch-zenoh.json5, and credentials.txt (random passwords) or tls/ (a test CA and certificates, "
        "made with openssl). On one machine by default (the router on loopback); with --router-host the "
        "router listens on every interface and the clients connect to that host.",
    )
    q.add_argument("dir", metavar="DIR", help="the folder to write into (made if missing)")
    q.add_argument(
        "--auth",
        choices=("acl", "mtls"),
        default="acl",
        help="user names and passwords (acl, default) or client certificates (mtls)",
    )
    q.add_argument(
        "--router-host",
        default="127.0.0.1",
        metavar="HOST",
        help="the router's address or host name as the clients reach it (default 127.0.0.1: "
        "everything on this machine)",
    )
    q.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"the router's port (default {DEFAULT_PORT})")
    q.add_argument(
        "--robots",
        nargs="+",
        default=["r1"],
        metavar="ID",
        help="robot ids, one bridge each, each allowed its own keys only (default r1)",
    )
    q.add_argument(
        "--prefix",
        metavar="PATH",
        help="where DIR's files will be on the hosts, for the paths written into them "
        "(default: DIR as given here, made absolute)",
    )
    q.add_argument("--force", action="store_true", help="overwrite existing files")
    q.set_defaults(handler=init_command)


def init_command(args: argparse.Namespace) -> int:
    if args.kind == "secured":
        return _secured(args)
    if args.kind == "service":
        text = service_toml(_zenoh_table(args.router, "service"))
    elif args.kind == "bridge":
        _check_robot(args.robot)
        text = bridge_toml(args.robot, args.robot_url, _zenoh_table(args.router, "bridge"))
    else:
        text = robot_json(args.url)
    if args.output == "-":
        sys.stdout.write(text)
        return 0
    path = Path(args.output)
    _check_free([path], args.force)
    _write(path, text)
    _check_loads(path)
    print(f"wrote {path}")
    return 0


# --- single files -------------------------------------------------------------------------------


def _host_port(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if sep and port.isdigit() and host and not host.endswith(":"):
        return host.strip("[]"), int(port)
    return text.strip("[]"), DEFAULT_PORT


def _host(host: str) -> str:
    return f"[{host}]" if ":" in host else host


def _zenoh_table(router: str | None, role: str) -> str:
    if router is None:
        if role == "service":
            return (
                "[zenoh]\n"
                "# One machine: a zenoh peer listening on tcp/127.0.0.1:7447 only (the embedded default);\n"
                "# the bridge and the other programs connect there. To go through a router instead:\n"
                '#   mode = "client"\n#   connect = ["tcp/ROUTER:7447"]\n#   listen = []\n'
                "# or name a zenoh JSON5 file (deploy/zenoh/*.json5, pepper-pomdp init secured):\n"
                '#   config = "service-zenoh.json5"   # read beside this file\n'
                'config = ""\n'
            )
        return (
            "[zenoh]\n"
            "# One machine: a zenoh peer that connects to the service on tcp/127.0.0.1:7447 (the\n"
            "# embedded default) and listens on a loopback port of its own. Through a router:\n"
            '#   mode = "client"\n#   connect = ["tcp/ROUTER:7447"]\n#   listen = []\n'
            "# or name a zenoh JSON5 file (read beside this file when relative):\n"
            '#   config = "bridge-r1-zenoh.json5"\n'
            'config = ""\n'
        )
    host, port = _host_port(router)
    return (
        "[zenoh]\n"
        "# A zenoh client of the router: it listens on nothing and opens one connection there.\n"
        "# If the router cannot be reached at start, the program exits (systemd starts it again);\n"
        "# once connected, a lost router is reconnected to in the background.\n"
        'mode = "client"\n'
        f'connect = ["tcp/{_host(host)}:{port}"]\n'
        "listen = []\n"
    )


def service_toml(zenoh_table: str, *, robots: Iterable[str] = ("*",)) -> str:
    listed = ", ".join(json.dumps(r) for r in robots)
    return f"""\
# The dialogue service's settings: pepper-pomdp serve --config THIS-FILE
# (written by pepper-pomdp init). Every key is optional; the full list is in
# service/config.py and service/dialogue/settings.py of the source.

# Which robots this service serves: ["*"] for any id, or a list, e.g. ["r1", "r2"].
robots = [{listed}]

# The POMDP model: "paper" (built in) or a .toml / .pomdp / .pomdpx file.
model = "paper"
# A policy trained for it (pepper-pomdp train -o policy.json); without one the
# service trains Q-learning at start and caches the result.
# policy = "policy.json"

# What the robots hear and do: the bridges get it from this file (and only from
# here). A table changes only what it names.
# [observations.speech]
# vocabulary = {{ "howdy" = "greet" }}   # added to the default phrases
# [actions.Greet]
# say = "Hi there."                    # keeps Greet's animation

{zenoh_table}
[log]
# auto: readable lines on a terminal, JSON lines otherwise (journald, containers).
format = "auto"
level = "info"
"""


def bridge_toml(robot: str, robot_url: str, zenoh_table: str, *, robot_side: str = "") -> str:
    side = (
        f'robot_side = "{robot_side}"\n'
        if robot_side
        else '# robot_side = "127.0.0.1:9600"   # talk to the robot side on the robot\'s Python 2.7 instead\n'
    )
    return f"""\
# The NAOqi bridge's settings: pepper-bridge --config THIS-FILE
# (written by pepper-pomdp init). Every key is optional; the full list is in
# bridge_naoqi/config.py of the source. --robot and --robot-url override the two below.

# The robot's id on the bus (pepper/{robot}/...), and NAOqi's address
# (NAOqi 2.5: tcp://HOST:9559; 2.9: tcps://HOST:9503).
robot = "{robot}"
robot_url = "{robot_url}"
{side}
# What a command from the bus may make the robot do, whoever sent it:
# commands per second (and how many at once), characters to say, postures.
rate_limit = 5.0
burst = 10
max_say = 300
speech_markup = false
postures = ["Stand", "StandInit", "StandZero", "Crouch"]
# Animation paths allowed (default: every stock animation for a standing Pepper).
# animations = ["animations/Stand/Gestures/*"]
# Where the robot goes when the service is lost.
idle_posture = "Stand"
# Warn after this many seconds without a service for this robot id.
service_wait = 10.0

# The robot side's settings (python -m bridge_naoqi.robot --help lists them).
[robot_settings]
# hear_feedback = "off"

{zenoh_table}
[log]
format = "auto"
level = "info"
"""


def robot_json(url: str) -> str:
    settings = {
        "url": url,
        "connect_timeout_s": 3.0,
        "reconnect_max_s": 5.0,
        "watchdog_period_s": 0.5,
        "watchdog_timeout_s": 1.0,
        "people_timeout_s": 3.0,
        "sonar": False,
        "touch": True,
        "speech_min_confidence": 0.4,
        "hear_feedback": "eyes",
        "asr_language": None,
    }
    return json.dumps(settings, indent=2) + "\n"


def _check_loads(path: Path) -> None:
    """Read back what was written, with the loader that will read it."""
    if path.suffix == ".toml" and path.name.startswith("service"):
        from pepper_pomdp.config import load_config

        load_config(path)
    elif path.suffix == ".toml":
        from pepper_pomdp.files import decode_toml

        decode_toml(path.read_bytes(), dict, str(path), ConfigError)
    elif path.suffix == ".json5":
        import zenoh

        from pepper_pomdp.runtime.zenoh_config import zenoh_reason

        try:
            zenoh.Config.from_file(str(path))
        except Exception as exc:  # zenoh's ZError
            raise ConfigError(f"{path}: written, but zenoh cannot read it: {zenoh_reason(exc)}") from None
    elif path.suffix == ".json":
        json.loads(path.read_text(encoding="utf-8"))


# --- a secured topology -------------------------------------------------------------------------


def _check_robot(robot: str) -> None:
    if not ROBOT_ID.match(robot):
        raise ConfigError(f"robot id {robot!r}: letters, digits, - and _ only")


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


def _secured(args: argparse.Namespace) -> int:
    for robot in args.robots:
        _check_robot(robot)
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
    connect = f"{scheme}/{_host(host)}:{args.port}"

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
    _check_free(paths, args.force)
    folder.mkdir(parents=True, exist_ok=True)
    for name, text in files.items():
        _write(folder / name, text, private=name in secret)
    for path in paths:
        _check_loads(path)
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


def _check_free(paths: list[Path], force: bool) -> None:
    if force:
        return
    taken = [str(p) for p in paths if p.exists()]
    if taken:
        raise ConfigError(f"{taken[0]} exists: keeping it (--force overwrites)")


def _write(path: Path, text: str, *, private: bool = False) -> None:
    try:
        if path.parent != Path():
            path.parent.mkdir(parents=True, exist_ok=True)
        if private:
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
            os.fchmod(fd, 0o600)
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                f.write(text)
        else:
            path.write_text(text, encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{path}: cannot write it: {exc.strerror}") from None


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
