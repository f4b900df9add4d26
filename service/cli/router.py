"""``pepper-pomdp router``: a zenoh router from the installed package, for hosts without Docker.

eclipse-zenoh's Python session in router mode routes between clients and
peers as ``zenohd`` does (without zenohd's plugins: no REST API, no
storages). It takes the shipped router configurations by name (``plain``,
``acl``, ``mtls``, ``fleet-a``, ``fleet-b``: ``deploy/zenoh/router*.json5``,
installed with the package) or a file's path, then the usual zenoh flags on
top. Without ``--config`` it is a router on ``tcp/127.0.0.1:7447`` only.

It says where it listens (stdout, and the log), tells systemd it is ready
(``Type=notify``), pings the watchdog, and closes its session on SIGINT or
SIGTERM, then exits 0.
"""

from __future__ import annotations

import argparse
import json
import signal
import socket
import threading
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

import structlog

from pepper_pomdp import __version__
from pepper_pomdp.errors import ConfigError

__all__ = ["add_commands", "router_command"]

log = structlog.get_logger("pepper_pomdp.router")

#: Without --config: a router for this machine only.
LOOPBACK_ROUTER = "tcp/127.0.0.1:7447"


def _zenoh_version() -> str:
    try:
        return version("eclipse-zenoh")
    except PackageNotFoundError:  # pragma: no cover - zenoh is a dependency
        return "unknown"


def add_commands(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    from pepper_pomdp.deploy import ROUTER_CONFIGS

    names = ", ".join(f"{name} ({file})" for name, file in ROUTER_CONFIGS.items())
    p = sub.add_parser(
        "router",
        help="run a zenoh router (eclipse-zenoh in router mode) with a shipped configuration or your own",
        description="A zenoh router for the topologies of deploy/README.md, from the installed package "
        f"(no Docker, no zenohd). --config takes a shipped configuration by name: {names}; or a zenoh "
        "JSON5 file. The shipped ones listen on every interface (tcp/0.0.0.0:7447 or tls/0.0.0.0:7447) "
        "and name their credentials under /etc/pepper-pomdp/ (move them with --listen and --cfg, or with "
        f"files from pepper-pomdp init). Without --config: a router on {LOOPBACK_ROUTER} only, no "
        "authentication. Prints where it listens once it does; stops cleanly on SIGINT/SIGTERM.",
    )
    p.add_argument(
        "--version", action="version", version=f"pepper-pomdp router {__version__} (eclipse-zenoh {_zenoh_version()})"
    )
    config = p.add_argument(
        "-c",
        "--config",
        metavar="NAME|FILE",
        help=f"a shipped router configuration ({', '.join(ROUTER_CONFIGS)}) or a zenoh JSON5 file",
    )
    config.completer = _complete_config  # type: ignore[attr-defined]  # read by argcomplete
    p.add_argument("--list", action="store_true", help="print the shipped router configurations' paths and exit")
    group = p.add_argument_group("zenoh", "the usual flags of zenoh programs (override the configuration)")
    group.add_argument(
        "-l",
        "--listen",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="endpoint to listen on instead of the configuration's (repeatable), "
        "e.g. tcp/127.0.0.1:7447; port 0 picks a free one",
    )
    group.add_argument(
        "-e",
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="another router to connect to (repeatable), e.g. tcp/192.0.2.10:7447",
    )
    group.add_argument(
        "--cfg",
        action="append",
        default=[],
        metavar="KEY:VALUE",
        help="set one zenoh configuration key to a JSON5 value, e.g. "
        'transport/auth/usrpwd/dictionary_file:"/etc/zenoh/credentials.txt"',
    )
    p.set_defaults(handler=router_command)


def _complete_config(prefix: str, **kwargs: Any) -> list[str]:
    """Shell completion of --config: the shipped names, then JSON5 files."""
    from argcomplete.completers import FilesCompleter

    from pepper_pomdp.deploy import ROUTER_CONFIGS

    return [n for n in ROUTER_CONFIGS if n.startswith(prefix)] + list(FilesCompleter(("json5",))(prefix, **kwargs))


def resolve_config(name: str) -> Path:
    """The file ``--config`` names: a shipped router configuration's name, or a path."""
    from pepper_pomdp.deploy import ROUTER_CONFIGS, router_config_file

    path = Path(name).expanduser()
    if path.is_file():
        return path
    shipped = router_config_file(name)
    if shipped is not None and "/" not in name:
        return shipped
    if path.exists():
        raise ConfigError(f"--config {name}: not a file")
    raise ConfigError(
        f"--config {name}: no such file, nor a shipped router configuration (those are: {', '.join(ROUTER_CONFIGS)})"
    )


def _free_port(host: str) -> int:
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as sock:
        sock.bind((host, 0))
        return int(sock.getsockname()[1])


def _fix_ports(endpoints: list[str]) -> list[str]:
    """``tcp/HOST:0`` (and ``tls/``) with a free port chosen here, so that what is said is where it listens."""
    import re

    fixed = []
    for endpoint in endpoints:
        m = re.fullmatch(r"((?:tcp|tls)/)(\[[^\]]+\]|[^:#?]+):0((?:[?#].*)?)", endpoint)
        if m:
            host = m[2].strip("[]")
            endpoint = f"{m[1]}{m[2]}:{_free_port(host)}{m[3]}"
        fixed.append(endpoint)
    return fixed


def build_router_config(args: argparse.Namespace) -> tuple[Any, str]:
    """The zenoh configuration ``args`` ask for, and what to call it in messages."""
    import zenoh

    from pepper_pomdp.runtime.zenoh_config import (
        apply_flags,
        config_value,
        configured_endpoints,
        insert_setting,
        zenoh_reason,
    )

    zenoh.try_init_log_from_env()  # silent unless RUST_LOG is set
    if args.config:
        path = resolve_config(args.config)
        try:
            config = zenoh.Config.from_file(str(path))
        except Exception as exc:  # zenoh raises its own ZError for a bad file
            raise ConfigError(f"{path}: not a usable zenoh configuration: {zenoh_reason(exc)}") from None
        source = str(path)
    else:
        config = zenoh.Config()
        insert_setting(config, "mode", '"router"', "default")
        insert_setting(config, "listen/endpoints", json.dumps([LOOPBACK_ROUTER]), "default")
        insert_setting(config, "scouting/multicast/enabled", "false", "default")
        source = "the default (loopback only)"
    mode = config_value(config, "mode")
    if mode != "router":
        raise ConfigError(
            f"{source}: a zenoh {mode or 'peer'} configuration, not a router's "
            '(mode: "router"); pepper-pomdp router runs routers only'
        )
    apply_flags(config, args)
    if config_value(config, "mode") != "router":
        raise ConfigError("--cfg mode: pepper-pomdp router runs routers only")
    listen = configured_endpoints(config, "listen/endpoints", "router")
    fixed = _fix_ports(listen)
    if fixed != listen:
        insert_setting(config, "listen/endpoints", json.dumps(fixed), "--listen")
    return config, source


def _secured(config: Any) -> str:
    """How clients are let in, in a few words."""
    from pepper_pomdp.runtime.zenoh_config import config_value

    acl = config_value(config, "access_control/enabled") is True
    if config_value(config, "transport/auth/usrpwd/dictionary_file"):
        how = "user names and passwords"
    elif config_value(config, "transport/link/tls/enable_mtls") is True:
        how = "mutual TLS"
    else:
        how = "no authentication"
    return how + (", access control" if acl else "")


def _list_configs() -> int:
    from pepper_pomdp.deploy import ROUTER_CONFIGS, ZENOH

    for name, file in ROUTER_CONFIGS.items():
        print(f"{name:8} {ZENOH / file}")
    return 0


def router_command(args: argparse.Namespace) -> int:
    from pepper_pomdp.runtime import sdnotify
    from pepper_pomdp.runtime.zenoh_config import configured_endpoints, open_session

    if args.list:
        return _list_configs()
    config, source = build_router_config(args)
    listen = configured_endpoints(config, "listen/endpoints", "router")
    connect = configured_endpoints(config, "connect/endpoints", "router")
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda signum, frame: stop.set()) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        session = open_session(config)  # one line if a file is missing, the port taken, ...
        try:
            zid = str(session.zid())
            where = ", ".join(listen) or "nothing"
            beyond = [e for e in listen if not _is_loopback(e)]
            log.info("router ready", zid=zid, listen=listen, connect=connect, config=source, clients=_secured(config))
            if beyond:
                log.warning("the router listens beyond loopback", endpoints=beyond, clients=_secured(config))
            print(f"zenoh router {zid} listening on {where} ({_secured(config)}; {source})", flush=True)
            sdnotify.ready(f"listening on {where}")
            _wait(stop)
            sdnotify.stopping()
        finally:
            session.close()
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    log.info("router stopped", zid=zid)
    return 0


def _wait(stop: threading.Event) -> None:
    """Until SIGINT or SIGTERM, pinging systemd's watchdog (or touching the heartbeat file)."""
    from pepper_pomdp.cli.stopping import wait_until_set
    from pepper_pomdp.runtime import sdnotify

    interval = sdnotify.watchdog_interval()
    heartbeat = sdnotify.heartbeat_file()
    periods = [interval / 2] if interval is not None else []
    if heartbeat is not None:
        periods.append(sdnotify.HEARTBEAT_PERIOD)
    period = min(periods) if periods else None
    while True:
        if interval is not None:
            sdnotify.watchdog_ping()
        if heartbeat is not None:
            sdnotify.touch_heartbeat(heartbeat)
        if wait_until_set(stop, period):
            return


def _is_loopback(endpoint: str) -> bool:
    """Whether a zenoh endpoint (``tcp/127.0.0.1:7447``, ``tls/[::1]:7447``) is on loopback."""
    import re

    from pepper_pomdp.runtime.access import is_loopback

    m = re.fullmatch(r"\w+/\[?([^\]#?]+?)\]?:\d+(?:[?#].*)?", endpoint)
    return m is not None and is_loopback(m[1])
