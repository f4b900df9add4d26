"""Who may read the service's HTTP endpoints (the live view, the metrics): credentials, and their limits.

No I/O beyond reading the credentials file, no HTTP library: the view's
aiohttp middleware and the metrics' WSGI wrapper both ask a ``Gate``.

- ``check_exposure``: an address beyond loopback needs credentials, or the
  operator's explicit ``--allow-open``; otherwise a one-line ConfigError.
- ``Gate.check``: HTTP basic authentication against ``user:password`` lines,
  with wrong attempts limited per client address: after ``allowed`` wrong
  ones, every request from that address is answered 429 (unchecked) for a
  delay that doubles with each further wrong attempt, up to ``max_delay``.
  An address's count is forgotten after ``forget`` seconds without a wrong
  attempt, or at its first right one. IPv6 clients are counted per /64 (one
  host usually holds the whole prefix). At most ``max_clients`` addresses
  are remembered; beyond, the one seen least recently is forgotten.
"""

from __future__ import annotations

import base64
import binascii
import hmac
import ipaddress
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from pepper_pomdp.errors import ConfigError

__all__ = ["Gate", "Verdict", "check_exposure", "is_loopback", "load_credentials"]

Verdict = Literal["ok", "unauthorised", "too_many"]


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def load_credentials(path: str) -> dict[str, str]:
    """``user:password`` lines, the format of zenoh's ``transport/auth/usrpwd`` dictionary file."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read the credentials: {exc.strerror}") from None
    except UnicodeDecodeError:
        raise ConfigError(f"{path}: the credentials are not UTF-8 text") from None
    users: dict[str, str] = {}
    for number, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        user, sep, password = line.partition(":")
        if not sep or not user or not password:
            raise ConfigError(f"{path}:{number}: expected user:password")
        users[user] = password
    if not users:
        raise ConfigError(f"{path}: no user:password line")
    return users


def check_exposure(
    flag: str, listen: str, host: str, *, credentials: object, credentials_flag: str, allow_open: bool
) -> None:
    """ConfigError when ``host`` is beyond loopback with no credentials and no ``--allow-open``."""
    if is_loopback(host) or credentials is not None or allow_open:
        return
    raise ConfigError(
        f"{flag} {listen} is beyond loopback and asks for no credentials: give {credentials_flag} FILE "
        f"(user:password lines), listen on 127.0.0.1, or add --allow-open to serve it to whoever reaches it"
    )


@dataclass(slots=True)
class _Client:
    failures: int = 0
    last_failure: float = 0.0
    blocked_until: float = 0.0


class Gate:
    """Basic-authentication checks against a set of credentials, with wrong attempts rate-limited."""

    def __init__(
        self,
        credentials: dict[str, str],
        *,
        allowed: int = 5,
        first_delay: float = 1.0,
        max_delay: float = 300.0,
        forget: float = 600.0,
        max_clients: int = 4096,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.credentials = {user: password.encode() for user, password in credentials.items()}
        self.allowed, self.first_delay, self.max_delay, self.forget = allowed, first_delay, max_delay, forget
        self.max_clients = max_clients
        self.clock = clock
        self._clients: OrderedDict[str, _Client] = OrderedDict()
        self._lock = threading.Lock()  # the metrics answer each request on a thread of its own
        #: Requests answered 401 (wrong or missing credentials) and 429 (too many wrong ones).
        self.refused = {"unauthorised": 0, "too_many": 0}

    def check(self, authorization: str | None, client: str | None) -> tuple[Verdict, float]:
        """The verdict on one request's ``Authorization`` header, and for 429 the seconds to wait."""
        with self._lock:
            return self._check(authorization, client)

    def _check(self, authorization: str | None, client: str | None) -> tuple[Verdict, float]:
        now = self.clock()
        address = _client_key(client)
        state = self._clients.get(address)
        if state is not None:
            self._clients.move_to_end(address)
            if now < state.blocked_until:
                self.refused["too_many"] += 1
                return "too_many", state.blocked_until - now
            if now - state.last_failure > self.forget:
                state.failures = 0
        if self._valid(authorization):
            if state is not None:
                del self._clients[address]
            return "ok", 0.0
        if state is None:
            state = self._clients[address] = _Client()
            while len(self._clients) > self.max_clients:
                self._clients.popitem(last=False)
        # A request without credentials is how every browser asks first: not an attempt.
        if authorization:
            state.failures += 1
            state.last_failure = now
            if state.failures >= self.allowed:
                delay = min(self.first_delay * 2 ** (state.failures - self.allowed), self.max_delay)
                state.blocked_until = now + delay
        self.refused["unauthorised"] += 1
        return "unauthorised", 0.0

    def _valid(self, authorization: str | None) -> bool:
        scheme, _, token = (authorization or "").partition(" ")
        if scheme.lower() != "basic" or len(token) > 4096:
            return False
        try:
            user, _, password = base64.b64decode(token.strip(), validate=True).decode("utf-8").partition(":")
        except (binascii.Error, UnicodeDecodeError):
            return False
        known = self.credentials.get(user)
        # Compared whatever the user, so that the time taken does not tell a known user name.
        ok = hmac.compare_digest(known if known is not None else b"\0" * 16, password.encode())
        return ok and known is not None


def _client_key(client: str | None) -> str:
    if not client:
        return "?"
    try:
        address = ipaddress.ip_address(client)
    except ValueError:
        return client[:64]
    if isinstance(address, ipaddress.IPv6Address):
        if address.ipv4_mapped is not None:
            return str(address.ipv4_mapped)
        return str(ipaddress.ip_network(f"{address}/64", strict=False))
    return str(address)
