"""The view's web server: the page, its static files and one WebSocket per page, fed from the bus.

aiohttp serves HTTP and WebSockets as plain tasks of the running asyncio
loop, without signal handlers of its own. Beside the dialogue service
(``serve --view-listen``) the view runs on a thread and an event loop of its
own (``run_in_thread``), so nothing it does (pages to feed, folding a burst of
snapshots) ever waits in line with the service's callbacks; it shares only
the interpreter, and no step of the view holds it long (see the bounds below).
Its bus is a zenoh session of its own, with a hand-off of its own: nothing
the view does touches the service's hand-off, and the service publishes with
DROP congestion control, so a view that falls behind loses snapshots
(counted as ``dropped``) and never holds up the service's puts.

Flow: zenoh's threads hand samples to the loop through the runtime's
``Handoff`` (one wake-up per batch); they are folded into the ``Fleet`` a
slice at a time (``FOLD_SLICE`` seconds, then the loop runs what else is
due); each page's sender then wakes. A page is sent every event of the robot
it shows (the turn log must not miss a turn) as soon as it is free to take
them, and the fleet list's summaries at most every ``FLEET_INTERVAL``
seconds, only for the robots that changed. A slow page therefore costs the
view a set of robot ids and a cursor, never a growing queue; if it falls
further behind than a robot's event log, it is sent the whole log again.

Bounds: messages over the payload cap are refused unread (``Fleet``); the
inbound queue holds at most ``QUEUE_BYTES`` of payloads; a robot's events go
to a page in messages of at most ``DETAIL_CHUNK`` bytes, at most
``SENDING_CHUNKS`` of them being sent at once over all pages; a page that
takes more than ``SEND_TIMEOUT`` seconds over one message (and the time its
size takes at ``SLOWEST_PAGE``) is cut off; at most
``MAX_PAGES`` pages at once; a page's own messages are at most
``PAGE_MESSAGE`` bytes of JSON of a known shape (``{"select": ROBOT}``),
anything else answered with an error; static files are the ones the view
ships, by name. Wrong credentials are rate-limited per client address
(``runtime.access.Gate``). A request the HTTP parser refuses is answered by
aiohttp (400) and logged in one line, at a bounded rate, never as a traceback.
"""

from __future__ import annotations

import asyncio
import json
import logging
import math
import ssl
import time
from collections.abc import Awaitable, Callable
from pathlib import Path
from typing import Any

import anyio
import anyio.abc
import anyio.from_thread
import anyio.lowlevel
import msgspec
import structlog
import zenoh

from pepper_pomdp.errors import ConfigError
from pepper_pomdp.runtime.access import Gate, is_loopback, load_credentials
from pepper_pomdp.runtime.bus import Bus, Inbound
from pepper_pomdp.schemas import keys
from pepper_pomdp.view.fleet import MAX_BYTES, MAX_PAYLOAD, Fleet

try:
    from aiohttp import WSMsgType, web
    from aiohttp.http_exceptions import HttpProcessingError
except ImportError:  # pragma: no cover - the message says what to install
    web = None  # type: ignore[assignment]

__all__ = [
    "DEFAULT_PORT",
    "FLEET_INTERVAL",
    "View",
    "is_loopback",
    "load_credentials",
    "parse_listen",
    "require_aiohttp",
    "tls_context",
]

log = structlog.get_logger("pepper_pomdp.view")

DEFAULT_PORT = 8470
FLEET_INTERVAL = 0.1
#: Snapshots waiting to be folded in (two seconds of 100 robots at 100 turns/s), at most ``QUEUE_BYTES`` of them.
QUEUE = 20_000
QUEUE_BYTES = 64 * 1024 * 1024
TICK = 0.5
#: Seconds of folding before the loop runs what else is due.
FOLD_SLICE = 0.005
#: Bytes of events in one message to a page, and such messages being sent at once over all pages.
DETAIL_CHUNK = 512 * 1024
SENDING_CHUNKS = 32
#: A page that takes longer than this over one message, plus its size at ``SLOWEST_PAGE`` bytes a
#: second, is cut off (it reconnects and starts afresh).
SEND_TIMEOUT = 10.0
SLOWEST_PAGE = 32 * 1024
MAX_PAGES = 256
PAGE_MESSAGE = 4096
#: Wrong messages from one page before it is closed.
PAGE_ERRORS = 20
#: Seconds between two log lines about the same kind of refused input.
LOG_INTERVAL = 10.0
STATIC = Path(__file__).parent / "static"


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


class _Select(msgspec.Struct, forbid_unknown_fields=True):
    """What a page says: the robot it shows. Strict, so that nothing unknown is even skipped over
    (skipping a deeply nested value would recurse as decoding it does)."""

    select: str


_page_decoder = msgspec.json.Decoder(_Select)
_encoder = msgspec.json.Encoder()


class _Throttled:
    """Log lines about refused input, at most one per ``interval`` per kind, with how many were not logged."""

    def __init__(self, interval: float = LOG_INTERVAL) -> None:
        self.interval = interval
        self._last: dict[str, float] = {}
        self._quiet: dict[str, int] = {}

    def __call__(self, kind: str, message: str, **fields: Any) -> None:
        now = time.monotonic()
        if now - self._last.get(kind, -math.inf) < self.interval:
            self._quiet[kind] = self._quiet.get(kind, 0) + 1
            return
        self._last[kind] = now
        unlogged = self._quiet.pop(kind, 0)
        log.warning(message, **fields, **({"not_logged_since": unlogged} if unlogged else {}))


class _ServerLog(logging.LoggerAdapter):
    """aiohttp's server logger: a request its parser refuses (too long a line, bad headers) is the
    client's fault, answered 400 by aiohttp; it gets a throttled line, not a traceback. Anything
    else is a bug in the view and keeps its traceback."""

    def __init__(self, throttled: _Throttled, counters: dict[str, int]) -> None:
        super().__init__(logging.getLogger("aiohttp.server"), {})
        self.throttled, self.counters = throttled, counters

    def exception(self, msg: object, *args: object, exc_info: Any = True, **kwargs: Any) -> None:
        if isinstance(exc_info, HttpProcessingError) and exc_info.code < 500:
            self.counters["bad_requests"] += 1
            self.throttled(
                "bad_request",
                "the view refused a malformed HTTP request",
                status=exc_info.code,
                reason=str(exc_info.message)[:120],
                bad_requests=self.counters["bad_requests"],
            )
            return
        super().exception(msg, *args, exc_info=exc_info, **kwargs)


class _Page:
    """One open page: which robot it shows, how far it has been sent, what changed since."""

    def __init__(self, ws: web.WebSocketResponse, request: web.Request) -> None:
        self.ws = ws
        self.request = request
        self.robot: str | None = None
        self.cursor = 0
        self.detail_due = False
        self.changed: set[str] = set()
        self.wake = asyncio.Event()
        self.fleet_sent = 0.0
        self.errors = 0


class View:
    """The live view of every robot on the bus, served over HTTP on ``host:port``."""

    def __init__(
        self,
        zenoh_config: zenoh.Config,
        host: str = "127.0.0.1",
        port: int = DEFAULT_PORT,
        *,
        history: int = 50,
        credentials: dict[str, str] | None = None,
        max_events: int = 400,
        tls: ssl.SSLContext | None = None,
        max_payload: int = MAX_PAYLOAD,
        max_robots: int = 1024,
        max_bytes: int = MAX_BYTES,
        max_pages: int = MAX_PAGES,
    ) -> None:
        require_aiohttp()
        self.zenoh_config = zenoh_config
        self.host, self.port = host, port
        self.history = history
        self.credentials = credentials
        self.gate = Gate(credentials) if credentials else None
        self.tls = tls
        self.fleet = Fleet(
            max_events=max(max_events, 4 * history), max_robots=max_robots, max_payload=max_payload, max_bytes=max_bytes
        )
        self.max_pages = max_pages
        #: The view's own refusals: malformed HTTP requests, wrong page messages, pages cut off or turned away.
        self.refused = {"bad_requests": 0, "page_errors": 0, "pages_cut_off": 0, "pages_refused": 0}
        self.pages: set[_Page] = set()
        self.url = ""
        self._throttled = _Throttled()
        self._sending: asyncio.Semaphore | None = None
        self._oversized_logged = 0

    # -- lifecycle ---------------------------------------------------------------

    async def run(self, *, task_status: anyio.abc.TaskStatus[str] = anyio.TASK_STATUS_IGNORED) -> None:
        """Serve until cancelled; ``task_status`` gets the page's address once it is up."""
        self._sending = asyncio.Semaphore(SENDING_CHUNKS)
        # Every subscription goes through the hand-off's bounded queue: should the view ever
        # fall that far behind, it drops the oldest and counts them, never growing. Payloads
        # over the cap are not even copied out of zenoh.
        capacity = max(256, min(QUEUE, QUEUE_BYTES // max(1, self.fleet.max_payload)))
        async with Bus[Inbound](self.zenoh_config, capacity=capacity, max_payload=self.fleet.max_payload) as bus:
            bus.subscribe(f"{keys.PREFIX}/*/state/*", "obs", droppable=True)
            bus.subscribe(keys.command("*"), "cmd", droppable=True)
            bus.subscribe(keys.result("*"), "result", droppable=True)
            bus.watch_liveliness(keys.alive("*", "*"))
            runner = web.AppRunner(
                self._app(), access_log=None, handle_signals=False, logger=_ServerLog(self._throttled, self.refused)
            )
            await runner.setup()
            try:
                site = web.TCPSite(runner, self.host, self.port, ssl_context=self.tls)
                try:
                    await site.start()
                except OSError as exc:
                    raise ConfigError(
                        f"the view cannot listen on {self.host}:{self.port}: {exc.strerror or exc}"
                    ) from None
                port = runner.addresses[0][1]
                shown = f"[{self.host}]" if ":" in self.host else self.host
                self.url = f"{'https' if self.tls else 'http'}://{shown}:{port}/"
                log.info("view ready", url=self.url, auth=self.credentials is not None, tls=self.tls is not None)
                task_status.started(self.url)
                async with anyio.create_task_group() as tg:
                    tg.start_soon(self._ticker)
                    await self._consume(bus)
            finally:
                with anyio.move_on_after(3, shield=True):  # a page that does not answer the close
                    for page in list(self.pages):
                        await page.ws.close()
                    await runner.cleanup()

    async def run_in_thread(self, *, task_status: anyio.abc.TaskStatus[str] = anyio.TASK_STATUS_IGNORED) -> None:
        """``run`` on a thread and an event loop of its own, until cancelled (then it is stopped and waited for).

        For a view in another program's process: its pages and its folding never wait
        in line with that program's callbacks, nor those with it.
        """
        portal_cm = anyio.from_thread.start_blocking_portal(name="view")
        portal = await anyio.to_thread.run_sync(portal_cm.__enter__)
        try:
            future, url = await anyio.to_thread.run_sync(portal.start_task, self.run)
            task_status.started(url)
            await asyncio.wrap_future(future)
        finally:
            # Stopped and waited for on a worker thread: this loop goes on meanwhile.
            with anyio.CancelScope(shield=True):
                await anyio.to_thread.run_sync(portal.call, portal.stop, True)
                await anyio.to_thread.run_sync(portal_cm.__exit__, None, None, None)

    async def _consume(self, bus: Bus) -> None:
        fleet = self.fleet
        while True:
            batch = await bus.handoff.batch()
            changed: set[str] = set()
            started = time.perf_counter()
            now = time.time()
            for item in batch:
                if item.kind == "alive":
                    robot = fleet.on_alive(item.key, item.alive, now)
                else:
                    robot = fleet.on_sample(item.key, item.payload, now, item.size)
                if robot is not None:
                    changed.add(robot)
                if time.perf_counter() - started > FOLD_SLICE:  # a burst: let the rest of the loop run
                    self._changed(changed)
                    changed = set()
                    await anyio.lowlevel.checkpoint()
                    started = time.perf_counter()
                    now = time.time()
            fleet.counters["dropped"] = bus.handoff.dropped
            self._changed(changed)
            self._log_oversized()

    def _log_oversized(self) -> None:
        count = self.fleet.counters["oversized"]
        if count != self._oversized_logged and self.fleet.last_oversized is not None:
            self._oversized_logged = count
            key, size = self.fleet.last_oversized
            self._throttled(
                "oversized",
                "the view refused a message over its payload cap, unread",
                key=key[:200],
                size=size,
                cap=self.fleet.max_payload,
                oversized=count,
                hint="--view-max-payload BYTES lifts the cap",
            )

    async def _ticker(self) -> None:
        while True:
            await anyio.sleep(TICK)
            self._changed(set(self.fleet.tick(time.time())))

    def _changed(self, robots: set[str]) -> None:
        if not robots:
            return
        for page in self.pages:
            page.changed |= robots
            if page.robot in robots:
                page.detail_due = True
            page.wake.set()

    # -- HTTP ---------------------------------------------------------------------

    def _app(self) -> web.Application:
        app = web.Application(middlewares=[_basic_auth(self.gate)] if self.gate else [])
        app.router.add_get("/", self._index)
        app.router.add_get("/ws", self._websocket)
        app.router.add_get("/api/fleet", self._fleet_json)
        assets = {p.name: p for p in STATIC.iterdir() if p.is_file()}

        async def static(request: web.Request) -> web.StreamResponse:
            # Only the files the view ships, by name: no path is ever built from the request.
            path = assets.get(request.match_info["name"])
            if path is None:
                raise web.HTTPNotFound(text="no such file\n")
            return web.FileResponse(path, headers={"Cache-Control": "no-cache"})

        app.router.add_get("/static/{name}", static)
        return app

    async def _index(self, request: web.Request) -> web.StreamResponse:
        return web.FileResponse(STATIC / "index.html", headers={"Cache-Control": "no-cache"})

    async def _fleet_json(self, request: web.Request) -> web.StreamResponse:
        now = time.time()
        body = (
            b'{"robots":'
            + self.fleet.summaries_json(sorted(self.fleet.robots), now)
            + b',"counters":'
            + _encoder.encode(self.counters())
            + b"}"
        )
        return web.Response(body=body, content_type="application/json")

    def counters(self) -> dict[str, int]:
        """The fleet's counters and the view's own refusals."""
        refused = dict(self.refused)
        if self.gate is not None:
            refused.update(self.gate.refused)
        return {**self.fleet.counters, **refused}

    async def _websocket(self, request: web.Request) -> web.StreamResponse:
        if len(self.pages) >= self.max_pages:
            self.refused["pages_refused"] += 1
            self._throttled("pages", "the view turned a page away: too many open", pages=len(self.pages))
            raise web.HTTPServiceUnavailable(text=f"the view serves at most {self.max_pages} pages at once\n")
        # No compression: a page's link is loopback or a LAN, and zlib's state would be per page.
        ws = web.WebSocketResponse(heartbeat=20.0, max_msg_size=PAGE_MESSAGE, compress=False)
        await ws.prepare(request)
        page = _Page(ws, request)
        page.changed = set(self.fleet.robots)
        self.pages.add(page)
        sender = asyncio.ensure_future(self._send_loop(page))
        try:
            await self._send(page, _encoder.encode({"type": "hello", "history": self.history}))
            page.wake.set()
            async for message in ws:
                if message.type == WSMsgType.TEXT:
                    reply = self._on_page_message(page, message.data)
                elif message.type == WSMsgType.BINARY:
                    reply = self._page_error(page, "binary frames are not understood")
                else:  # ERROR: a frame over PAGE_MESSAGE, or a broken one (aiohttp closes the socket)
                    self._page_error(page, f"a broken or oversized frame ({ws.exception()})")
                    break
                if reply is not None:
                    await self._send(page, reply)
                if page.errors >= PAGE_ERRORS:
                    await ws.close(code=1008, message=b"too many messages the view does not understand")
                    break
        except (ConnectionError, RuntimeError, TimeoutError):  # the page went away, or took too long, mid-send
            pass
        finally:
            self.pages.discard(page)
            sender.cancel()
        return ws

    def _on_page_message(self, page: _Page, text: str) -> bytes | None:
        try:
            robot = keys.check_robot_id(_page_decoder.decode(text).select)
        except (msgspec.DecodeError, ValueError) as exc:
            return self._page_error(page, f'expected {{"select": ROBOT}}: {str(exc)[:200]}')
        if robot != page.robot:
            page.robot, page.cursor, page.detail_due = robot, 0, True
            page.wake.set()
        return None

    def _page_error(self, page: _Page, what: str) -> bytes:
        page.errors += 1
        self.refused["page_errors"] += 1
        self._throttled(
            "page_error",
            "a page sent something the view does not understand",
            error=what[:200],
            client=page.request.remote,
            page_errors=self.refused["page_errors"],
        )
        return _encoder.encode({"type": "error", "error": what})

    async def _send_loop(self, page: _Page) -> None:
        loop = asyncio.get_running_loop()
        try:
            while not page.ws.closed:
                await page.wake.wait()
                page.wake.clear()
                if page.detail_due and page.robot is not None:
                    page.detail_due = False
                    await self._send_detail(page)
                if page.changed:
                    wait = page.fleet_sent + FLEET_INTERVAL - loop.time()
                    if wait > 0:
                        loop.call_later(wait, page.wake.set)
                    else:
                        changed, page.changed = page.changed, set()
                        page.fleet_sent = loop.time()
                        await self._send(
                            page,
                            b'{"type":"fleet","robots":'
                            + self.fleet.summaries_json(sorted(changed), time.time())
                            + b',"counters":'
                            + _encoder.encode(self.counters())
                            + b"}",
                        )
        except (ConnectionError, RuntimeError):  # the page went away mid-send
            pass
        except TimeoutError:
            self.refused["pages_cut_off"] += 1
            self._throttled(
                "slow_page",
                "the view cut off a page that took too long over a message",
                client=page.request.remote,
                timeout=SEND_TIMEOUT,
            )
            transport = page.request.transport
            if transport is not None:
                transport.abort()  # what it had not taken goes with it

    async def _send_detail(self, page: _Page) -> None:
        """The shown robot's events since the page's cursor, in messages of at most ``DETAIL_CHUNK`` bytes."""
        assert page.robot is not None and self._sending is not None
        robot = _encoder.encode(page.robot)
        view = self.fleet.robots.get(page.robot)
        if view is None:
            await self._send(page, b'{"type":"detail","robot":' + robot + b',"reset":true,"events":[],"state":null}')
            return
        reset, events = view.since(page.cursor)
        reset = reset or page.cursor == 0
        state = _encoder.encode(view.detail())
        first = 0
        while True:
            size, last = 0, first
            while last < len(events) and (last == first or size + len(events[last][1]) <= DETAIL_CHUNK):
                size += len(events[last][1])
                last += 1
            chunk = events[first:last]
            final = last >= len(events)
            message = b"".join(
                (
                    b'{"type":"detail","robot":',
                    robot,
                    b',"reset":',
                    b"true" if reset else b"false",
                    b',"events":[',
                    b",".join(e for _, e in chunk),
                    b'],"state":',
                    state if final else b"null",
                    b"}",
                )
            )
            async with self._sending:  # bounded: bytes on their way to pages, over all pages
                await self._send(page, message)
            if page.robot != view.robot:  # the page chose another robot meanwhile: that one is due now
                return
            if chunk:
                page.cursor = chunk[-1][0]
            if final:
                return
            reset, first = False, last

    @staticmethod
    async def _send(page: _Page, message: bytes) -> None:
        async with asyncio.timeout(SEND_TIMEOUT + len(message) / SLOWEST_PAGE):
            await page.ws.send_frame(message, WSMsgType.TEXT)


Handler = Callable[["web.Request"], Awaitable["web.StreamResponse"]]


def _basic_auth(gate: Gate) -> Any:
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
