"""The view's web server: its lifecycle, the bus it folds into the ``Fleet``, and its HTTP routes.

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
due); each page's sender then wakes (``pages``: what a page is sent, when).

Bounds: messages over the payload cap are refused unread (``Fleet``); the
inbound queue holds at most ``QUEUE_BYTES`` of payloads; the pages' own
bounds are in ``pages``; static files are the ones the view ships, by name.
Wrong credentials are rate-limited per client address (``listen.basic_auth``),
and refused input is logged at a bounded rate (``refusals``).
"""

from __future__ import annotations

import asyncio
import ssl
import time
from pathlib import Path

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
from pepper_pomdp.view.listen import DEFAULT_PORT, basic_auth, beside, parse_listen, require_aiohttp, tls_context
from pepper_pomdp.view.pages import FLEET_INTERVAL, MAX_PAGES, Page, Pages
from pepper_pomdp.view.refusals import ServerLog, Throttled

try:
    from aiohttp import web
except ImportError:  # pragma: no cover - the message says what to install
    web = None  # type: ignore[assignment]

__all__ = [
    "DEFAULT_PORT",
    "FLEET_INTERVAL",
    "View",
    "beside",
    "is_loopback",
    "load_credentials",
    "parse_listen",
    "require_aiohttp",
    "tls_context",
]

log = structlog.get_logger("pepper_pomdp.view")

#: Snapshots waiting to be folded in (two seconds of 100 robots at 100 turns/s), at most ``QUEUE_BYTES`` of them.
QUEUE = 20_000
QUEUE_BYTES = 64 * 1024 * 1024
TICK = 0.5
#: Seconds of folding before the loop runs what else is due.
FOLD_SLICE = 0.005
STATIC = Path(__file__).parent / "static"

_encoder = msgspec.json.Encoder()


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
        self.url = ""
        self._throttled = Throttled()
        self._pages = Pages(
            self.fleet,
            history=history,
            max_pages=max_pages,
            refused=self.refused,
            throttled=self._throttled,
            counters=self.counters,
        )
        self._oversized_logged = 0

    @property
    def pages(self) -> set[Page]:
        """The pages open now."""
        return self._pages.open

    # -- lifecycle ---------------------------------------------------------------

    async def run(self, *, task_status: anyio.abc.TaskStatus[str] = anyio.TASK_STATUS_IGNORED) -> None:
        """Serve until cancelled; ``task_status`` gets the page's address once it is up."""
        # Every subscription goes through the hand-off's bounded queue: should the view ever
        # fall that far behind, it drops the oldest and counts them, never growing. Payloads
        # over the cap are not even copied out of zenoh.
        capacity = max(256, min(QUEUE, QUEUE_BYTES // max(1, self.fleet.max_payload)))
        async with Bus[Inbound](self.zenoh_config, capacity=capacity, max_payload=self.fleet.max_payload) as bus:
            # Beliefs, health reports, and the hand-overs (``Handover`` on pepper/*/state/owner).
            bus.subscribe(f"{keys.PREFIX}/*/state/*", "obs", droppable=True)
            bus.subscribe(keys.command("*"), "cmd", droppable=True)
            bus.subscribe(keys.result("*"), "result", droppable=True)
            bus.watch_liveliness(keys.alive("*", "*"))
            # The services sharing the robots, and those leaving: who serves each robot follows from them (``owners``).
            bus.watch_liveliness(keys.service_member("*"))
            bus.watch_liveliness(keys.service_leaving("*"))
            await self._find_members(bus)
            runner = web.AppRunner(
                self._app(), access_log=None, handle_signals=False, logger=ServerLog(self._throttled, self.refused)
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
                    await self._pages.close()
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

    async def _find_members(self, bus: Bus) -> None:
        """Which services share the robots as the view starts, asked once as a bridge asks: their
        tokens, arriving one by one afterwards, are no change of hands (unanswered: learnt as they come)."""
        found = await bus.tokens_now(keys.service_member("*"), keys.service_leaving("*"))
        if found is None:
            log.warning("no answer to which services share the robots: owners are learnt from their commands")
            return
        self.fleet.found_members(found)

    async def _consume(self, bus: Bus) -> None:
        fleet = self.fleet
        changed_pages = self._pages.changed
        while True:
            batch = await bus.handoff.batch()
            changed: set[str] = set()
            started = time.perf_counter()
            now = time.time()
            for item in batch:
                if item.kind == "alive" and keys.service_token(item.key) is not None:
                    if fleet.on_member(item.key, item.alive, now):  # any robot may have another owner now
                        changed |= fleet.robots.keys()
                    continue
                if item.kind == "alive":
                    robot = fleet.on_alive(item.key, item.alive, now)
                else:
                    robot = fleet.on_sample(item.key, item.payload, now, item.size)
                if robot is not None:
                    changed.add(robot)
                if time.perf_counter() - started > FOLD_SLICE:  # a burst: let the rest of the loop run
                    changed_pages(changed)
                    changed = set()
                    await anyio.lowlevel.checkpoint()
                    started = time.perf_counter()
                    now = time.time()
            fleet.counters["dropped"] = bus.handoff.dropped
            changed_pages(changed)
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
            self._pages.changed(set(self.fleet.tick(time.time())))

    # -- HTTP ---------------------------------------------------------------------

    def _app(self) -> web.Application:
        app = web.Application(middlewares=[basic_auth(self.gate)] if self.gate else [])
        app.router.add_get("/", self._index)
        app.router.add_get("/ws", self._pages.websocket)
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
        body = b"{" + self._pages.fleet_json(sorted(self.fleet.robots), time.time()) + b"}"
        return web.Response(body=body, content_type="application/json")

    def counters(self) -> dict[str, int]:
        """The fleet's counters and the view's own refusals."""
        refused = dict(self.refused)
        if self.gate is not None:
            refused.update(self.gate.refused)
        return {**self.fleet.counters, **refused}
