"""One place that builds a zenoh configuration, for every program of the project.

Precedence, lowest first: the embedded default (or a zenoh JSON5 file, which
replaces it), the ``[zenoh]`` table of the program's own configuration, then
the usual flags of zenoh programs: ``--mode/-m``, ``--connect/-e``,
``--listen/-l``, ``--zenoh-config``, ``--no-multicast-scouting``,
``--cfg KEY:VALUE``. (``--config`` is the program's own TOML configuration,
so zenoh's file is ``--zenoh-config``.)

The embedded default is one machine, no router: peer mode, multicast
scouting off, timestamps on, a one-second lease so a hung peer is noticed
within about a second, and room on each link for a burst of commands
(``TX_QUEUE_BATCHES``). The service listens on ``tcp/127.0.0.1:7447``; the
other programs connect there. Nothing listens beyond loopback unless told to.

``open_session`` opens a session and, when zenoh cannot, says in one line
which endpoints and why: nothing listens there, something listens but
refused the session (credentials, certificates), the listen port is taken,
or zenoh's own reason without its Rust source locations.
"""

from __future__ import annotations

import argparse
import json
import re
import socket
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import zenoh

from pepper_pomdp.errors import ConfigError
from pepper_pomdp.files import Table

__all__ = [
    "CREDENTIAL_FILES",
    "DEFAULT_ENDPOINT",
    "TX_QUEUE_BATCHES",
    "Role",
    "ZenohFlags",
    "ZenohSpec",
    "add_zenoh_arguments",
    "apply_flags",
    "check_credential_files",
    "config_value",
    "configured_endpoints",
    "insert_setting",
    "open_session",
    "zenoh_config",
    "zenoh_reason",
]

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"

#: Whether a program listens on the default endpoint (the service) or connects to it.
Role = Literal["listen", "connect"]


class ZenohSpec(Table):
    config: str = ""
    mode: Literal["peer", "client", "router"] | None = None
    listen: list[str] | None = None
    connect: list[str] | None = None


LOOPBACK_ANY_PORT = "tcp/127.0.0.1:0"

#: Batches (of up to 64 KiB) a link may queue for the priorities the service publishes
#: on: commands (interactive-high) and snapshots and health (data). Zenoh's default, 2,
#: holds a few hundred commands; when the process is short of CPU its transmit thread
#: falls behind a burst of decisions, and zenoh then drops DROP-controlled messages
#: (every command) with nothing said nor counted. 16 is zenoh's maximum; batches are
#: allocated only when needed ("lazy", zenoh's default), so an idle link costs nothing.
TX_QUEUE_BATCHES = 16

_EMBEDDED = {
    "mode": '"peer"',
    "scouting/multicast/enabled": "false",
    "timestamping/enabled": "true",
    "transport/link/tx/lease": "1000",
    "transport/link/tx/keep_alive": "4",
    "transport/link/tx/queue/size/interactive_high": str(TX_QUEUE_BATCHES),
    "transport/link/tx/queue/size/data": str(TX_QUEUE_BATCHES),
}


def add_zenoh_arguments(parser: argparse.ArgumentParser) -> None:
    group = parser.add_argument_group("zenoh", "the usual flags of zenoh programs (override the configuration)")
    group.add_argument("-m", "--mode", choices=("peer", "client", "router"), help="zenoh session mode")
    group.add_argument(
        "-e",
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="endpoint to connect to, e.g. tcp/127.0.0.1:7447 (repeatable)",
    )
    group.add_argument(
        "-l",
        "--listen",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="endpoint to listen on (repeatable); the default listens on loopback only",
    )
    group.add_argument("--zenoh-config", metavar="FILE", help="a zenoh JSON5 configuration file")
    group.add_argument("--no-multicast-scouting", action="store_true", help="disable multicast scouting")
    group.add_argument(
        "--cfg",
        action="append",
        default=[],
        metavar="KEY:VALUE",
        help="set one zenoh configuration key to a JSON5 value, e.g. transport/link/tx/lease:1000",
    )


#: zenoh appends where in its Rust source an error was made: " at /…/orchestrator.rs:447."
_RUST_LOCATION = re.compile(r"\s*\bat \S+\.rs:\d+\.?")
#: A JSON5 error as zenoh shows it: Json5Err(Message { msg: "...", location: ... })
_JSON5_MESSAGE = re.compile(r'msg: "((?:[^"\\]|\\.)*)"')
#: The position line of a JSON5 parse error: " --> 1:39"
_JSON5_POSITION = re.compile(r"-->\s*(\d+):(\d+)")


@dataclass(frozen=True, kw_only=True)
class ZenohFlags:
    """What the flags of ``add_zenoh_arguments`` said, for code below the command line."""

    mode: str | None = None
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    zenoh_config: str | None = None
    no_multicast_scouting: bool = False
    cfg: tuple[str, ...] = ()

    @classmethod
    def from_arguments(cls, args: argparse.Namespace) -> ZenohFlags:
        return cls(
            mode=args.mode,
            connect=tuple(args.connect),
            listen=tuple(args.listen),
            zenoh_config=args.zenoh_config,
            no_multicast_scouting=args.no_multicast_scouting,
            cfg=tuple(args.cfg),
        )


def zenoh_reason(exc: BaseException) -> str:
    """zenoh's error text for a person, on one line: no Rust source locations, no parse diagrams."""
    text = _RUST_LOCATION.sub("", str(exc))
    message = _JSON5_MESSAGE.search(text)
    if message:
        text = message[1].replace('\\"', '"')
    elif "\n" in text:
        position = _JSON5_POSITION.search(text)
        last = [line.strip(" =|") for line in text.splitlines() if line.strip().startswith("=")]
        text = (last[-1] if last else " ".join(text.split())) + (
            f" (line {position[1]}, column {position[2]})" if position else ""
        )
    return " ".join(text.split()) or type(exc).__name__


def insert_setting(config: zenoh.Config, key: str, value: str, where: str) -> None:
    """Set ``key`` to the JSON5 ``value``; a ConfigError naming ``where`` (a flag, a file) if zenoh refuses it."""
    try:
        config.insert_json5(key, value)
    except Exception as exc:  # zenoh raises its own ZError for a bad key or value
        raise ConfigError(f"{where}: zenoh refused {key} = {value}: {zenoh_reason(exc)}") from None


def zenoh_config(
    role: Role,
    spec: ZenohSpec | None = None,
    args: argparse.Namespace | ZenohFlags | None = None,
) -> zenoh.Config:
    """The zenoh configuration for a program of the given ``role``."""
    # zenoh says why a connection was refused (credentials, certificates) only
    # in its own log: let RUST_LOG=zenoh=info show it.
    zenoh.try_init_log_from_env()
    spec = spec or ZenohSpec()
    file = getattr(args, "zenoh_config", None) or spec.config
    if file:
        try:
            config = zenoh.Config.from_file(file)
        except Exception as exc:
            raise ConfigError(f"{file}: not a usable zenoh configuration: {zenoh_reason(exc)}") from None
    else:
        config = zenoh.Config()
        for key, value in _EMBEDDED.items():
            insert_setting(config, key, value, "embedded default")
        if role == "listen":
            insert_setting(config, "listen/endpoints", json.dumps([DEFAULT_ENDPOINT]), "embedded default")
        else:
            insert_setting(config, "connect/endpoints", json.dumps([DEFAULT_ENDPOINT]), "embedded default")
            # zenoh's own default would listen on every interface; a connecting peer
            # still listens (other peers may reach it), but on loopback only.
            insert_setting(config, "listen/endpoints", json.dumps([LOOPBACK_ANY_PORT]), "embedded default")
    if spec.mode is not None:
        insert_setting(config, "mode", json.dumps(spec.mode), "[zenoh] mode")
    for name, endpoints in (("listen", spec.listen), ("connect", spec.connect)):
        if endpoints is not None:
            insert_setting(config, f"{name}/endpoints", json.dumps(endpoints), f"[zenoh] {name}")
    if args is not None:
        apply_flags(config, args)
    return config


def apply_flags(config: zenoh.Config, args: argparse.Namespace | ZenohFlags) -> None:
    """The usual zenoh flags (``--mode``, ``--connect``, ``--listen``, ``--no-multicast-scouting``,
    ``--cfg``) on top of ``config``; those ``args`` lacks are left alone."""
    if getattr(args, "mode", None):
        insert_setting(config, "mode", json.dumps(args.mode), "--mode")
    connect: Sequence[str] = getattr(args, "connect", []) or []
    listen: Sequence[str] = getattr(args, "listen", []) or []
    if connect:
        insert_setting(config, "connect/endpoints", json.dumps(list(connect)), "--connect")
    if listen:
        insert_setting(config, "listen/endpoints", json.dumps(list(listen)), "--listen")
    if getattr(args, "no_multicast_scouting", False):
        insert_setting(config, "scouting/multicast/enabled", "false", "--no-multicast-scouting")
    for item in getattr(args, "cfg", []) or []:
        key, sep, value = item.partition(":")
        if not sep or not key:
            raise ConfigError(f"--cfg {item!r}: expected KEY:VALUE, e.g. transport/link/tx/lease:1000")
        insert_setting(config, key, value, f"--cfg {item}")


# --- opening a session, with a failure said in one line -------------------------------------------

_PROBE_TIMEOUT = 1.0
#: The operating system's reason inside zenoh's text: "… [127.0.0.1:7447: Address already in use (os error 98)]"
_OS_ERROR = re.compile(r"([A-Z][^:\[\]]*) \(os error \d+\)")


#: The files a zenoh configuration may name for TLS and for user names and passwords, and what each is.
CREDENTIAL_FILES = {
    "transport/link/tls/root_ca_certificate": "TLS root CA certificate",
    "transport/link/tls/listen_certificate": "TLS certificate",
    "transport/link/tls/listen_private_key": "TLS private key",
    "transport/link/tls/connect_certificate": "TLS client certificate",
    "transport/link/tls/connect_private_key": "TLS client private key",
    "transport/auth/usrpwd/dictionary_file": "user name and password dictionary",
}


def _endpoint_settings(config: zenoh.Config) -> list[tuple[str, str]]:
    """(key, value) of the settings written into endpoints: ``tls/host:port#root_ca_certificate=FILE;...``."""
    mode = config_value(config, "mode") or "peer"
    found = []
    for kind in ("connect", "listen"):
        for endpoint in configured_endpoints(config, f"{kind}/endpoints", mode):
            _, _, settings = endpoint.partition("#")
            for item in settings.split(";"):
                key, sep, value = item.partition("=")
                if sep and f"transport/link/tls/{key}" in CREDENTIAL_FILES:
                    found.append((f"transport/link/tls/{key}", value))
    return found


def check_credential_files(config: zenoh.Config) -> None:
    """ConfigError naming the first certificate, key or password file the configuration names that
    cannot be read (zenoh itself would only fail to connect, which reads as wrong credentials)."""
    named = [(key, config_value(config, key)) for key in CREDENTIAL_FILES] + _endpoint_settings(config)
    for key, path in named:
        if not isinstance(path, str) or not path:
            continue
        what = CREDENTIAL_FILES[key]
        try:
            with open(path, "rb") as f:
                f.read(1)
        except FileNotFoundError:
            raise ConfigError(f"{key}: the {what} {path} does not exist") from None
        except IsADirectoryError:
            raise ConfigError(f"{key}: the {what} {path} is a directory, not a file") from None
        except OSError as exc:
            raise ConfigError(f"{key}: the {what} {path} cannot be read: {exc.strerror}") from None


def open_session(config: zenoh.Config) -> zenoh.Session:
    """``zenoh.open(config)``; ConfigError naming the endpoints and the cause if it fails (or the
    certificate, key or password file that cannot be read, before trying)."""
    check_credential_files(config)
    try:
        return zenoh.open(config)
    except Exception as exc:  # zenoh raises ZError for every kind of failure
        raise ConfigError(describe_open_failure(config, exc)) from None


def config_value(config: zenoh.Config, key: str) -> Any:
    """The value of ``key`` as JSON, None when unset."""
    try:
        return json.loads(config.get_json(key))
    except Exception:  # an unset key, or not JSON: nothing to say about it
        return None


def configured_endpoints(config: zenoh.Config, key: str, mode: str) -> list[str]:
    """The endpoints at ``key`` (``listen/endpoints``, ...) for a program in ``mode``."""
    value = config_value(config, key)
    if isinstance(value, dict):  # zenoh's per-mode defaults
        value = value.get(mode, [])
    return [str(e) for e in value] if isinstance(value, list) else []


def _host_port(endpoint: str) -> tuple[str, int] | None:
    """HOST and PORT of a ``tcp/…`` or ``tls/…`` endpoint, or None for other links."""
    m = re.fullmatch(r"(?:tcp|tls)/\[?([^\]#]+?)\]?:(\d+)(?:[?#].*)?", endpoint)
    return (m[1], int(m[2])) if m else None


def _probe(endpoint: str) -> str:
    """What a plain TCP connection to ``endpoint`` finds there, said for a person."""
    address = _host_port(endpoint)
    if address is None:
        return ""
    try:
        with socket.create_connection(address, timeout=_PROBE_TIMEOUT):
            pass
    except ConnectionRefusedError:
        return "nothing listens there (connection refused)"
    except TimeoutError:
        return f"no answer within {_PROBE_TIMEOUT:g} s"
    except OSError as exc:
        return exc.strerror or str(exc)
    return (
        "something listens there but refused the zenoh session: wrong user name or password, a "
        "certificate it does not accept, or not a zenoh router of this kind (RUST_LOG=zenoh=info "
        "shows zenoh's reason)"
    )


def describe_open_failure(config: zenoh.Config, exc: BaseException) -> str:
    """One line: which session could not be opened, to or on which endpoints, and why."""
    cause = zenoh_reason(exc)
    mode = config_value(config, "mode") or "peer"
    connect = configured_endpoints(config, "connect/endpoints", mode)
    listen = configured_endpoints(config, "listen/endpoints", mode)
    if "Unable to connect" in cause and connect:
        found = [(e, why) for e in connect[:3] if (why := _probe(e))]
        if len(connect) == 1 and found:
            detail = found[0][1]
        else:
            detail = "; ".join(f"{e}: {why}" for e, why in found) or cause
        return f"cannot open the zenoh session ({mode}) to {', '.join(connect)}: {detail}"
    if "listener" in cause or "bind" in cause:
        os_error = _OS_ERROR.search(cause)
        reason = os_error[1] if os_error else cause
        return (
            f"cannot open the zenoh session ({mode}): cannot listen on {', '.join(listen) or 'its endpoints'}: {reason}"
        )
    where = "; ".join(
        part
        for part in (
            f"connect {', '.join(connect)}" if connect else "",
            f"listen {', '.join(listen)}" if listen else "",
        )
        if part
    )
    return f"cannot open the zenoh session ({mode}{', ' + where if where else ''}): {cause}"
