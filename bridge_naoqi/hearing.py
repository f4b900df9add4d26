"""What the robot hears, for ``bridge.Bridge``: the service's catalogue, the vocabulary, the bridge's health.

The bridge queries ``pepper/{robot}/cfg/catalogue`` whenever asked to (at
start, when a service's token appears, when a catalogue is put there), takes
the first reply that is this robot's, small enough, valid and true to its
version, gives the robot its phrases, and says in one line, and in
``BridgeHealth`` on ``pepper/{robot}/state/bridge``, whether the recogniser
can hear them (see ``bridge`` for the whole story).
"""

from __future__ import annotations

import inspect
import time
from typing import Any

import anyio
import msgspec

from pepper_pomdp.bridge_naoqi.robot.link import RobotLink
from pepper_pomdp.runtime.bus import Bus, Fetched
from pepper_pomdp.schemas import BridgeHealth, Catalogue, decoder_for, encode, keys

from .catalogue import MAX_REPORTED, Catalogues, InUse, verified

#: How long a catalogue query may take; at most one query this often.
_CATALOGUE_TIMEOUT_S = 2.0
_CATALOGUE_GAP_S = 0.2
#: A catalogue payload larger than this is refused unread.
MAX_CATALOGUE_BYTES = 1 << 20
#: Seconds between two health messages that say the same.
HEALTH_PERIOD_S = 30.0


class Hearing:
    """The bridge's catalogue in use and what it says of the robot's hearing (a part of ``Bridge``)."""

    robot: str
    link: RobotLink
    log: Any

    def _init_hearing(self, postures: list[str], animations: list[str], max_say: int) -> None:
        self.catalogues = Catalogues(postures, animations, self.robot, max_say)
        self.in_use: InUse = self.catalogues.adopt(None)
        self.known = frozenset(self.in_use.actions)
        #: The recogniser's state as the robot link last reported it (None: not reported).
        self.asr: dict[str, Any] | None = None
        self._hearing_said: tuple[Any, ...] | None = None
        self._health_sent: tuple[bytes, float] = (b"", float("-inf"))
        self._fetch_wanted: anyio.Event | None = None

    def _want_catalogue(self) -> None:
        if self._fetch_wanted is not None:
            self._fetch_wanted.set()

    async def _fetch_catalogues(self, bus: Bus) -> None:
        """Query the catalogue whenever asked to; one query at a time, at most one per ``_CATALOGUE_GAP_S``."""
        assert self._fetch_wanted is not None
        while True:
            await self._fetch_wanted.wait()
            self._fetch_wanted = anyio.Event()
            try:
                replies = await anyio.to_thread.run_sync(bus.fetch, keys.catalogue(self.robot), _CATALOGUE_TIMEOUT_S)
            except Exception as exc:  # a closing session, a query the router refuses
                self.log.warning(
                    "catalogue query failed; keeping the catalogue in use",
                    error=short(str(exc), 200),
                    catalogue=self.in_use.version or "shipped defaults",
                )
                replies = []
            catalogue = self._first_usable(replies)
            if catalogue is not None and catalogue.version != self.in_use.version:
                await self._adopt(bus, catalogue)
            await anyio.sleep(_CATALOGUE_GAP_S)

    def _first_usable(self, replies: list[Fetched]) -> Catalogue | None:
        """The first reply that is this robot's, small enough, valid and true to its version."""
        for key, payload, _service, _attachment in replies:
            if key != keys.catalogue(self.robot):
                continue
            if len(payload) > MAX_CATALOGUE_BYTES:
                self.log.warning(
                    "catalogue refused unread: too big", key=key, bytes=len(payload), limit=MAX_CATALOGUE_BYTES
                )
                continue
            try:
                catalogue = decoder_for(Catalogue).decode(payload)
            except msgspec.DecodeError as exc:
                self.log.warning("catalogue refused: it does not fit the schema", key=key, error=short(str(exc), 200))
                continue
            wrong = verified(catalogue)
            if wrong:
                self.log.warning("catalogue refused", key=key, why=wrong)
                continue
            return catalogue
        return None

    async def _adopt(self, bus: Bus, catalogue: Catalogue) -> None:
        before = self.in_use
        self.in_use = self.catalogues.adopt(catalogue)
        self.known = frozenset(self.in_use.actions)
        self.log.info(
            "catalogue from the service in use",
            catalogue=catalogue.version,
            previous=before.version or "shipped defaults",
            actions=len(self.known),
            refused=len(self.in_use.refused),
            phrases=len(self.in_use.vocabulary),
        )
        if self.in_use.vocabulary != before.vocabulary:
            await anyio.to_thread.run_sync(self._give_vocabulary, self.in_use.vocabulary)
        self._hearing(bus)

    def _give_vocabulary(self, words: list[str]) -> None:
        """The phrases for the robot's recogniser (a link without ``set_vocabulary`` keeps its settings')."""
        set_vocabulary = getattr(self.link, "set_vocabulary", None)
        if set_vocabulary is None:
            return
        try:
            set_vocabulary(list(words))
        except NotImplementedError:  # a link that cannot take one: it keeps its settings'
            return
        except Exception:  # the link's own trouble: it says so; the bridge goes on
            self.log.exception("the robot link could not take the vocabulary", phrases=len(words))

    def _asr_status(self, bus: Bus, status: Any) -> None:
        if not isinstance(status, dict):
            self.log.warning("recogniser status from the robot link is not a dict: ignored", status=short(repr(status)))
            return
        self.asr = status
        self._hearing(bus)

    def health(self) -> BridgeHealth:
        """What the bridge says on ``pepper/{robot}/state/bridge`` now (bounded)."""
        words = len(self.in_use.vocabulary)
        asr = self.asr or {}
        state, reason = str(asr.get("state", "unknown")), short(str(asr.get("reason", "")), 200)
        if state not in ("listening", "deaf", "unknown"):
            state, reason = "unknown", f"the robot link said {short(state, 40)!r}"
        if words == 0:
            state, reason = "deaf", "empty vocabulary"
        elif not self.asr:
            reason = (
                "the robot link does not report the recogniser's state"
                if not takes(self.link.start, "on_asr")
                else "not reported yet"
            )
        refused = dict(list(self.in_use.refused.items())[:MAX_REPORTED])
        return BridgeHealth(
            robot=self.robot,
            asr=state,  # type: ignore[arg-type]
            reason=reason,
            words=words,
            missing_intents=[short(i, 80) for i in self.in_use.missing[:64]],
            catalogue=self.in_use.version,
            refused={short(k, 80): short(v, 200) for k, v in refused.items()},
        )

    def _hearing(self, bus: Bus) -> None:
        """A line when what the robot can hear changed, and the health message."""
        health = self.health()
        said = (health.asr, health.reason, tuple(health.missing_intents), health.words)
        if said != self._hearing_said:
            self._hearing_said = said
            source = self.in_use.source
            if health.asr == "deaf":
                self.log.warning(
                    "the speech recogniser is deaf: Pepper hears nothing said",
                    reason=health.reason,
                    phrases=health.words,
                    vocabulary_from=source,
                    missing=health.missing_intents or None,
                )
            elif health.missing_intents:
                self.log.warning(
                    "the vocabulary has no phrase for some intents the model needs: Pepper cannot hear them",
                    missing=health.missing_intents,
                    phrases=health.words,
                    vocabulary_from=source,
                    asr=health.asr,
                )
            elif health.asr == "listening":
                self.log.info("speech recogniser listening", phrases=health.words, vocabulary_from=source)
            else:  # not connected yet, or a link that does not say
                self.log.debug(
                    "speech recogniser state not known",
                    phrases=health.words,
                    vocabulary_from=source,
                    reason=health.reason or None,
                )
        self._send_health(bus, health)

    def _send_health(self, bus: Bus, health: BridgeHealth, *, force: bool = False) -> None:
        content = encode(health)
        if content == self._health_sent[0] and not force:
            return
        self._health_sent = (content, time.monotonic())
        health.stamp = time.time()
        bus.put(keys.bridge_state(self.robot), encode(health))

    async def _health_loop(self, bus: Bus) -> None:
        """The health message again every ``HEALTH_PERIOD_S``, for whoever came to listen since."""
        while True:
            await anyio.sleep(HEALTH_PERIOD_S)
            self._send_health(bus, self.health(), force=True)


def takes(method: Any, name: str) -> bool:
    """Whether ``method`` has a parameter ``name`` (a robot link of an older version may not)."""
    try:
        return name in inspect.signature(method).parameters
    except (TypeError, ValueError):
        return False


def short(text: str | None, limit: int = 80) -> str:
    """``text`` cut for a log line: a peer decides how long ids and names are."""
    if text is None:
        return ""
    return text if len(text) <= limit else text[: limit - 3] + "..."
