"""The view's open pages: one WebSocket each, what it shows, and what it is sent when.

A page is sent every event of the robot it shows (the turn log must not miss
a turn) as soon as it is free to take them, and the fleet list's summaries
(with each robot's owner and the count of robots per service) at most every
``FLEET_INTERVAL`` seconds, only for the robots that changed. A slow page
therefore costs the view a set of robot ids and a cursor, never a growing
queue; if it falls further behind than a robot's event log, it is sent the
whole log again.

Bounds: a robot's events go to a page in messages of at most
``DETAIL_CHUNK`` bytes, at most ``SENDING_CHUNKS`` of them being sent at once
over all pages; a page that takes more than ``SEND_TIMEOUT`` seconds over one
message (and the time its size takes at ``SLOWEST_PAGE``) is cut off; at most
``MAX_PAGES`` pages at once; a page's own messages are at most
``PAGE_MESSAGE`` bytes of JSON of a known shape (``{"select": ROBOT}``),
anything else answered with an error, and a page that sends ``PAGE_ERRORS``
of those is closed.
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Callable

import msgspec

from pepper_pomdp.schemas import keys
from pepper_pomdp.view.fleet import Fleet
from pepper_pomdp.view.refusals import Throttled

try:
    from aiohttp import WSMsgType, web
except ImportError:  # pragma: no cover - the view says what to install (listen.require_aiohttp)
    web = None  # type: ignore[assignment]

__all__ = ["FLEET_INTERVAL", "MAX_PAGES", "Page", "Pages"]

FLEET_INTERVAL = 0.1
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


class _Select(msgspec.Struct, forbid_unknown_fields=True):
    """What a page says: the robot it shows. Strict, so that nothing unknown is even skipped over
    (skipping a deeply nested value would recurse as decoding it does)."""

    select: str


_page_decoder = msgspec.json.Decoder(_Select)
_encoder = msgspec.json.Encoder()


class Page:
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


class Pages:
    """Every open page of one view, fed from its ``Fleet``.

    ``refused`` is the view's dict of refusals (``page_errors``, ``pages_cut_off``,
    ``pages_refused`` are counted here); ``counters`` gives what the fleet list shows
    under the robots.
    """

    def __init__(
        self,
        fleet: Fleet,
        *,
        history: int,
        max_pages: int,
        refused: dict[str, int],
        throttled: Throttled,
        counters: Callable[[], dict[str, int]],
    ) -> None:
        self.fleet = fleet
        self.history = history
        self.max_pages = max_pages
        self.refused = refused
        self.throttled = throttled
        self.counters = counters
        self.open: set[Page] = set()
        self._sending: asyncio.Semaphore | None = None

    def changed(self, robots: set[str]) -> None:
        """These robots changed: each page's fleet list is due for them, and a page showing one its events."""
        if not robots:
            return
        for page in self.open:
            page.changed |= robots
            if page.robot in robots:
                page.detail_due = True
            page.wake.set()

    def fleet_json(self, robots: list[str], now: float) -> bytes:
        """The fleet list's part for ``robots``: their summaries, the services with their robots, the counters."""
        return (
            b'"robots":'
            + self.fleet.summaries_json(robots, now)
            + b',"services":'
            + _encoder.encode(self.fleet.services())
            + b',"counters":'
            + _encoder.encode(self.counters())
        )

    async def close(self) -> None:
        for page in list(self.open):
            await page.ws.close()

    async def websocket(self, request: web.Request) -> web.StreamResponse:
        if self._sending is None:  # made on the loop that serves the pages
            self._sending = asyncio.Semaphore(SENDING_CHUNKS)
        if len(self.open) >= self.max_pages:
            self.refused["pages_refused"] += 1
            self.throttled("pages", "the view turned a page away: too many open", pages=len(self.open))
            raise web.HTTPServiceUnavailable(text=f"the view serves at most {self.max_pages} pages at once\n")
        # No compression: a page's link is loopback or a LAN, and zlib's state would be per page.
        ws = web.WebSocketResponse(heartbeat=20.0, max_msg_size=PAGE_MESSAGE, compress=False)
        await ws.prepare(request)
        page = Page(ws, request)
        page.changed = set(self.fleet.robots)
        self.open.add(page)
        sender = asyncio.ensure_future(self._send_loop(page))
        try:
            await _send(page, _encoder.encode({"type": "hello", "history": self.history}))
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
                    await _send(page, reply)
                if page.errors >= PAGE_ERRORS:
                    await ws.close(code=1008, message=b"too many messages the view does not understand")
                    break
        except (ConnectionError, RuntimeError, TimeoutError):  # the page went away, or took too long, mid-send
            pass
        finally:
            self.open.discard(page)
            sender.cancel()
        return ws

    def _on_page_message(self, page: Page, text: str) -> bytes | None:
        try:
            robot = keys.check_robot_id(_page_decoder.decode(text).select)
        except (msgspec.DecodeError, ValueError) as exc:
            return self._page_error(page, f'expected {{"select": ROBOT}}: {str(exc)[:200]}')
        if robot != page.robot:
            page.robot, page.cursor, page.detail_due = robot, 0, True
            page.wake.set()
        return None

    def _page_error(self, page: Page, what: str) -> bytes:
        page.errors += 1
        self.refused["page_errors"] += 1
        self.throttled(
            "page_error",
            "a page sent something the view does not understand",
            error=what[:200],
            client=page.request.remote,
            page_errors=self.refused["page_errors"],
        )
        return _encoder.encode({"type": "error", "error": what})

    async def _send_loop(self, page: Page) -> None:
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
                        body = self.fleet_json(sorted(changed), time.time())
                        await _send(page, b'{"type":"fleet",' + body + b"}")
        except (ConnectionError, RuntimeError):  # the page went away mid-send
            pass
        except TimeoutError:
            self.refused["pages_cut_off"] += 1
            self.throttled(
                "slow_page",
                "the view cut off a page that took too long over a message",
                client=page.request.remote,
                timeout=SEND_TIMEOUT,
            )
            transport = page.request.transport
            if transport is not None:
                transport.abort()  # what it had not taken goes with it

    async def _send_detail(self, page: Page) -> None:
        """The shown robot's events since the page's cursor, in messages of at most ``DETAIL_CHUNK`` bytes."""
        assert page.robot is not None and self._sending is not None
        robot = _encoder.encode(page.robot)
        view = self.fleet.robots.get(page.robot)
        if view is None:
            await _send(page, b'{"type":"detail","robot":' + robot + b',"reset":true,"events":[],"state":null}')
            return
        reset, events = view.since(page.cursor)
        reset = reset or page.cursor == 0
        state = _encoder.encode(self.fleet.detail(view))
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
                await _send(page, message)
            if page.robot != view.robot:  # the page chose another robot meanwhile: that one is due now
                return
            if chunk:
                page.cursor = chunk[-1][0]
            if final:
                return
            reset, first = False, last


async def _send(page: Page, message: bytes) -> None:
    async with asyncio.timeout(SEND_TIMEOUT + len(message) / SLOWEST_PAGE):
        await page.ws.send_frame(message, WSMsgType.TEXT)
