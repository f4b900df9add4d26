"""Where and how the view listens: its address, TLS, credentials, and its zenoh settings beside a service.

Every request (the page, its files, the WebSocket) needs one of the
credentials when there are any; wrong ones are rate-limited per client
address (``runtime.access.Gate``).
"""

from __future__ import annotations

import json
import math
import ssl
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

import zenoh

from pepper_pomdp.errors import ConfigError
from pepper_pomdp.runtime.access import Gate

try:
    from aiohttp import web
except ImportError:  # pragma: no cover - the message says what to install
    web = None  # type: ignore[assignment]

__all__ = ["DEFAULT_PORT", "basic_auth", "beside", "parse_listen", "require_aiohttp", "tls_context"]

DEFAULT_PORT = 8470


def require_aiohttp() -> None:
    if web is None:
        raise ConfigError("the view needs aiohttp: pip install 'pepper-pomdp[view]'")


def parse_listen(text: str) -> tuple[str, int]:
    """``HOST:PORT`` (``[::1]:PORT`` for IPv6, or a port alone on loopback)."""
    host, sep, port = text.rpartition(":")
    if not sep:
        host, port = "127.0.0.1", text
    host = host.strip("[]") or "127.0.0.1"
    try:
        number = int(port)
    except ValueError:
        raise ConfigError(f"--view-listen {text!r}: expected HOST:PORT, e.g. 127.0.0.1:{DEFAULT_PORT}") from None
    if not 0 <= number <= 65535:
        raise ConfigError(f"--view-listen {text!r}: port {number} is not between 0 and 65535")
    return host, number


def tls_context(certificate: str, private_key: str) -> ssl.SSLContext:
    """A server TLS context from PEM files (the certificate may carry its chain)."""
    for path in (certificate, private_key):
        if not Path(path).is_file():
            raise ConfigError(f"{path}: no such file (the view's TLS certificate or key)")
    context = ssl.create_default_context(ssl.Purpose.CLIENT_AUTH)
    try:
        context.load_cert_chain(certificate, private_key)
    except (ssl.SSLError, OSError) as exc:
        raise ConfigError(f"{certificate}, {private_key}: not a usable TLS certificate and key: {exc}") from None
    return context


Handler = Callable[["web.Request"], Awaitable["web.StreamResponse"]]


def basic_auth(gate: Gate) -> Any:
    """Middleware: every request (the page, its files, the WebSocket) needs one of the credentials;
    an address that sent too many wrong ones is answered 429 for a while, unchecked."""

    @web.middleware
    async def check(request: web.Request, handler: Handler) -> web.StreamResponse:
        verdict, wait = gate.check(request.headers.get("Authorization"), request.remote)
        if verdict == "ok":
            return await handler(request)
        if verdict == "too_many":
            return web.Response(
                status=429,
                text="too many wrong credentials from this address: wait and try again\n",
                headers={"Retry-After": str(math.ceil(wait))},
            )
        return web.Response(
            status=401, text="credentials needed\n", headers={"WWW-Authenticate": 'Basic realm="pepper-pomdp view"'}
        )

    return check


def beside(service: zenoh.Config) -> zenoh.Config:
    """A zenoh configuration for a view in the service's process: the service's settings
    (credentials, TLS), connecting to where the service listens and connects, listening nowhere."""
    settings = json.loads(str(service))
    listen = (settings.get("listen") or {}).get("endpoints") or []
    connect = (settings.get("connect") or {}).get("endpoints") or []
    if isinstance(listen, dict):  # per-mode endpoints
        listen = [e for v in listen.values() for e in v]
    if isinstance(connect, dict):
        connect = [e for v in connect.values() for e in v]
    targets = [_reachable(e) for e in listen if not _port_zero(e)] + list(connect)
    try:
        config = zenoh.Config.from_json5(json.dumps(settings))
    except Exception as exc:  # zenoh's own ZError
        raise ConfigError(f"the view cannot take the service's zenoh settings: {exc}") from None
    for key, value in {
        "mode": json.dumps("client" if settings.get("mode") == "client" else "peer"),
        "listen/endpoints": "[]",
        "connect/endpoints": json.dumps(targets),
        "access_control/enabled": "false",  # the service's own session enforces its rules
        "scouting/multicast/enabled": "false",
    }.items():
        config.insert_json5(key, value)
    return config


def _port_zero(endpoint: str) -> bool:
    address = endpoint.split("#", 1)[0].split("?", 1)[0]
    return address.rsplit(":", 1)[-1] == "0"


def _reachable(endpoint: str) -> str:
    """An endpoint listening on every interface, as one to connect to on loopback."""
    for wildcard, loopback in (("/0.0.0.0:", "/127.0.0.1:"), ("/[::]:", "/[::1]:")):
        endpoint = endpoint.replace(wildcard, loopback)
    return endpoint
