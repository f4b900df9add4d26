"""The bus side of the bridge: observations out, commands in, results back, safety.

- Robot observations (from a ``RobotLink``) are validated against the bus
  schemas and published on ``pepper/{robot}/obs/<modality>``.
- Commands from ``pepper/{robot}/cmd/action`` are checked and carried out
  only within what the configuration allows (``BridgeConfig``: for this
  robot, an action of the catalogue, a bounded text with NAOqi's markup
  removed, an allowed posture and animation, within the rate limit); every
  command gets results on ``pepper/{robot}/evt/action``: ``started``, then
  ``done`` or ``failed``, or only ``rejected`` with the reason.
- The bridge holds ``pepper/{robot}/alive/bridge``. The dialogue service
  counts as up only while two things hold: its liveliness token
  ``pepper/{robot}/alive/service`` is there, *and* someone subscribes to
  this robot's observations (the matching status of a publisher on
  ``pepper/{robot}/obs/distance``): the service does, for as long as its
  zenoh session lives; watchers (``pepper-pomdp watch``) do not. When either
  goes, the current action is stopped and the robot goes to its idle
  posture; commands are refused until both are back. So a token forged on an
  open bus does not keep the robot acting once its service's session is
  gone. (A process that also subscribes to the observations is, to the
  bridge, a service: only the router's access control, deploy/README.md (d)
  and (e), tells them apart.)
- Services that share the robots (``[fleet] share``) hold
  ``pepper/@service/{id}/shared`` and put their id in each command
  (``ActionCommand.service``). A command that names a service is carried out
  only if that service is the one that serves the robot now by the rule the
  services follow (``schemas.ownership.Owners``: rendezvous hashing over the
  sharing services the bridge sees, and a robot changing hands stays with the
  service finishing its turn until its ``Handover`` on
  ``pepper/{robot}/state/owner``; asked when the bridge starts which services
  share, it keeps a robot with the one serving it across a change even before
  it has obeyed that one), so a service that lost the robot, or thinks it got
  it too early, is not obeyed: such a command is dropped, counted
  (``not_owner``) and logged at most once a minute. A
  command id already seen (of the last ``RECENT_COMMAND_IDS``) is dropped and
  counted (``duplicate``). A command that names no service is taken as before.
- When no service is up for this robot for ``service_wait`` seconds, the
  bridge warns, naming the robot ids it sees services alive for: a robot id
  that differs between service and bridge is not silent.
- What the robot hears and does comes from the service (``hearing``): the bridge queries
  ``pepper/{robot}/cfg/catalogue`` when it starts, when a service's token
  (``pepper/{robot}/alive/service`` or a service's own ``pepper/@service/*``)
  appears and when a catalogue is put there; it then takes the catalogue's
  actions (within its allow-lists, see ``catalogue``) and gives the robot the
  catalogue's phrases. Until one comes it uses the shipped defaults.
- No silent deafness: the bridge says in one line, at start and whenever it
  changes, when the recogniser is deaf (no vocabulary, ALSpeechRecognition
  held by another module, Autonomous Life's dialogue running: the link says
  which) or the vocabulary has no phrase for an intent the service's model
  needs, and publishes ``BridgeHealth`` on ``pepper/{robot}/state/bridge``
  when it changes and every ``HEALTH_PERIOD_S`` seconds.

Everything reaches one event loop through the service's ``Handoff``: robot
events from the link's threads, samples from zenoh's.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Literal

import anyio
import msgspec
import structlog
import zenoh

from pepper_pomdp.bridge_naoqi.robot.link import RobotLink
from pepper_pomdp.runtime import sdnotify
from pepper_pomdp.runtime.bus import Bus, Inbound
from pepper_pomdp.schemas import (
    MODALITIES,
    OBSERVATION_TYPES,
    ActionCommand,
    ActionResult,
    Handover,
    decoder_for,
    encode,
    keys,
)
from pepper_pomdp.schemas.ownership import Owners

from .catalogue import animation_allowed
from .config import BridgeConfig
from .hearing import Hearing, short, takes
from .speech import plain_speech

__all__ = ["Bridge", "RateLimit"]

#: How long a liveliness query for other robots' services may take.
_QUERY_TIMEOUT_S = 1.0
#: At most one "no service alive" warning this often.
_SERVICE_WARNING_PERIOD_S = 60.0
#: The service's own liveliness tokens (``pepper_pomdp.app.SERVICE_TOKEN_PREFIX``).
_SERVICE_TOKENS = f"{keys.PREFIX}/@service/*"
#: The tokens of the services that share the robots.
_SHARING_TOKENS = (keys.service_member("*"), keys.service_leaving("*"))
#: Ids of the commands carried out lately, remembered to drop one that comes again.
RECENT_COMMAND_IDS = 1024
#: Seconds a command from a service that does not serve the robot yet is kept, in case it gets
#: the robot (its Handover, or the end of the one serving it, still on the way here).
HANDOVER_HOLD_S = 0.5

log = structlog.get_logger("pepper_pomdp.bridge")


class RateLimit:
    """A token bucket: ``rate`` commands per second, bursts of up to ``burst``."""

    def __init__(self, rate: float, burst: int) -> None:
        self.rate, self.burst = rate, float(burst)
        self._tokens = float(burst)
        self._last = time.monotonic()

    def allow(self, now: float | None = None) -> bool:
        now = time.monotonic() if now is None else now
        self._tokens = min(self.burst, self._tokens + (now - self._last) * self.rate)
        self._last = now
        if self._tokens >= 1.0:
            self._tokens -= 1.0
            return True
        return False


@dataclass(frozen=True, slots=True)
class RobotEvent:
    """What the robot link reports, handed to the loop beside the bus's samples."""

    kind: Literal["obs", "result", "state", "asr"]
    data: Any


class Bridge(Hearing):
    def __init__(self, config: BridgeConfig, zenoh_config: zenoh.Config, link: RobotLink) -> None:
        self.config = config
        self.robot = config.robot
        self.zenoh_config = zenoh_config
        self.link = link
        self.limit = RateLimit(config.rate_limit, config.burst)
        self.postures = frozenset(config.postures)
        self._init_hearing(config.postures, config.animations, config.max_say)
        self.service_alive = False
        self.service_token = False  # pepper/{robot}/alive/service is there
        self.observed = False  # someone subscribes to pepper/{robot}/obs/distance
        self.robot_connected = False
        self.counts = {
            "observations": 0,
            "invalid_observations": 0,
            "commands": 0,
            "rejected": 0,
            "markup_removed": 0,
            "not_owner": 0,
            "duplicate": 0,
        }
        #: Who serves the robot when services share the robots, and the ids of recent commands.
        self.owners = Owners(assume_before=False, left_grace=0.0)
        self._recent: dict[str, None] = {}
        #: A command from the service the robot goes to next, kept for its Handover, and since when.
        self._held: tuple[ActionCommand, float] | None = None
        self._not_owner_logged = float("-inf")
        self.log = log.bind(robot=self.robot)
        self._service_changed = time.monotonic()
        self._service_warned = float("-inf")

    # -- the loop ----------------------------------------------------------------

    async def run(self, *, task_status: anyio.abc.TaskStatus[None] = anyio.TASK_STATUS_IGNORED) -> None:
        async with Bus[RobotEvent](self.zenoh_config) as bus:
            push = bus.handoff.push
            bus.subscribe(keys.command(self.robot), "cmd")
            bus.watch_liveliness(keys.alive(self.robot, "service"))
            bus.token(keys.alive(self.robot, "bridge"))
            # Never used to publish: its matching status says whether the service's
            # subscription to this robot's observations is there.
            presence_key = keys.observation(self.robot, MODALITIES[0])
            assert bus.session is not None
            presence = bus.session.declare_publisher(presence_key, encoding=zenoh.Encoding.APPLICATION_JSON)

            def on_matching(status: Any) -> None:  # zenoh's thread
                push(Inbound("alive", presence_key, b"", None, time.time(), bool(getattr(status, "matching", False))))

            matching = presence.declare_matching_listener(on_matching)
            on_matching(presence.matching_status)
            bus.subscribe(keys.catalogue(self.robot), "catalogue")
            bus.watch_liveliness(_SERVICE_TOKENS)
            for pattern in _SHARING_TOKENS:
                bus.watch_liveliness(pattern)
            await self._find_sharing(bus)
            bus.subscribe(keys.handover(self.robot), "handover")
            self._fetch_wanted = anyio.Event()
            self._fetch_wanted.set()  # at start
            self._give_vocabulary(self.in_use.vocabulary)
            callbacks: list[Any] = [
                lambda obs: push(RobotEvent("obs", obs), droppable=True),
                lambda cid, status, reason: push(RobotEvent("result", (cid, status, reason))),
                lambda state, reason: push(RobotEvent("state", (state, reason))),
            ]
            if takes(self.link.start, "on_asr"):
                callbacks.append(lambda status: push(RobotEvent("asr", status)))
            self.link.start(*callbacks)
            self.log.info("bridge ready", robot_url=self.config.robot_url, robot_side=self.config.robot_side or None)
            self._hearing(bus)
            sdnotify.ready()
            task_status.started()
            try:
                async with anyio.create_task_group() as tg:
                    tg.start_soon(sdnotify.watchdog_loop)
                    tg.start_soon(self._watch_for_service, bus)
                    tg.start_soon(self._fetch_catalogues, bus)
                    tg.start_soon(self._health_loop, bus)
                    while True:
                        for item in await bus.handoff.batch():
                            try:
                                self._handle(bus, item)
                            except Exception:  # a bug: logged, and the robot stays served
                                self.log.exception("internal error; the bridge goes on", kind=item.kind)
            finally:
                sdnotify.stopping()
                await anyio.to_thread.run_sync(self.link.close)
                for declared in (matching, presence):
                    try:
                        declared.undeclare()
                    except Exception:  # already gone with a closing session
                        pass

    async def _find_sharing(self, bus: Bus[RobotEvent]) -> None:
        """Which services share the robots as the bridge starts, asked once: their tokens, arriving one
        by one afterwards, are then no change of hands, and a later change keeps the robot with the
        service that served it until that one hands it over (``Owners.found``), even when the bridge
        has not obeyed it yet. Unanswered, the bridge learns who serves its robot from its commands."""
        found = await bus.tokens_now(*_SHARING_TOKENS, within=_QUERY_TIMEOUT_S)
        if found is None:
            self.log.warning("no answer to which services share the robots: their first commands may be refused")
            return
        tokens = [token for key in found if (token := keys.service_token(key))]
        self.owners.found(
            (zid for zid, kind in tokens if kind == "shared"), (zid for zid, kind in tokens if kind == "leaving")
        )

    def _handle(self, bus: Bus[RobotEvent], item: Inbound | RobotEvent) -> None:
        if isinstance(item, RobotEvent):
            if item.kind == "obs":
                self._observation(bus, item.data)
            elif item.kind == "result":
                self._publish_result(bus, *item.data)
            elif item.kind == "asr":
                self._asr_status(bus, item.data)
            else:
                self._robot_state(*item.data)
        elif item.kind == "cmd":
            self._command(bus, item.payload)
        elif item.kind == "catalogue":  # a service announces its catalogue: fetch it (the query's reply is used)
            self._want_catalogue()
        elif item.kind == "handover":
            self._handover(bus, item.payload)
        elif item.kind == "alive":
            token = keys.service_token(item.key)
            if token is not None:
                self.owners.token(token[0], token[1], item.alive, time.monotonic())
                self._carry_out_held(bus)  # the one it serves may have gone
                return
            if item.key.startswith(_SERVICE_TOKENS[:-1]):
                if item.alive:  # a service started: it may serve this robot from its first input on
                    self._want_catalogue()
                return
            if item.key == keys.observation(self.robot, MODALITIES[0]):
                self.observed = item.alive
            elif item.key == keys.alive(self.robot, "service"):
                self.service_token = item.alive
                if item.alive:
                    self._want_catalogue()
            else:
                # A token on a wildcard key (pepper/*/alive/service) intersects this
                # robot's, but speaks for no robot in particular: it does not count.
                self.log.warning(
                    "liveliness token on a key that is not this robot's: ignored",
                    key=short(item.key, 120),
                    alive=item.alive,
                )
                return
            self._service(self.service_token and self.observed)

    # -- robot → bus -------------------------------------------------------------

    def _observation(self, bus: Bus, obs: dict[str, Any]) -> None:
        modality = obs.get("modality")
        kind = OBSERVATION_TYPES.get(modality) if isinstance(modality, str) else None
        if kind is None or not isinstance(modality, str):
            self.counts["invalid_observations"] += 1
            self.log.warning("robot observation of an unknown modality", modality=modality)
            return
        try:
            message = msgspec.convert(obs.get("payload"), kind)
        except msgspec.ValidationError as exc:
            self.counts["invalid_observations"] += 1
            self.log.warning("robot observation does not fit the schema", modality=modality, error=str(exc))
            return
        self.counts["observations"] += 1
        # Not blocking on a congested link: the next reading supersedes this one, and a
        # blocked put would stall the loop that carries commands and results.
        bus.put(keys.observation(self.robot, modality), encode(message))

    def _publish_result(self, bus: Bus, command_id: str, status: str, reason: str, action: str | None = None) -> None:
        if status == "rejected":
            self.counts["rejected"] += 1
        result = ActionResult(id=command_id, status=status, reason=reason or "", action=action, stamp=time.time())  # type: ignore[arg-type]
        bus.put(keys.result(self.robot), encode(result), reliable=True)
        if status in ("failed", "rejected"):
            self.log.warning(f"command {status}", id=short(command_id), reason=short(reason, 200))
        else:
            self.log.info(f"command {status}", id=short(command_id))

    def _robot_state(self, state: str, reason: str) -> None:
        self.robot_connected = state == "connected"
        if self.robot_connected:
            self.log.info("robot connected", url=self.config.robot_url)
            sdnotify.status(f"robot {self.robot} connected")
        else:
            self.log.warning("robot disconnected: commands are rejected until it is back", reason=reason)
            sdnotify.status(f"robot {self.robot} disconnected: {reason}")

    # -- bus → robot -------------------------------------------------------------

    def _command(self, bus: Bus, payload: bytes) -> None:
        self.counts["commands"] += 1
        if len(payload) > self.config.max_command_bytes:
            self.counts["rejected"] += 1
            self.log.warning(
                "command refused unread: too big",
                key=keys.command(self.robot),
                bytes=len(payload),
                limit=self.config.max_command_bytes,
            )
            return
        try:
            command = decoder_for(ActionCommand).decode(payload)
        except msgspec.DecodeError as exc:
            command_id = _salvage_id(payload)
            self.log.warning("malformed command", key=keys.command(self.robot), error=str(exc), id=short(command_id))
            if command_id:
                self._publish_result(bus, command_id, "rejected", f"malformed command: {exc}")
            return
        self._act_on(bus, command)

    def _act_on(self, bus: Bus, command: ActionCommand) -> None:
        """Carry out a command read, unless this robot's service did not send it, or it is refused."""
        if not self._obeyed(command):
            self._hold_for_handover(command)
            return
        self._held = None  # the robot's service acts: what the next one sent meanwhile came too early
        reason = self._refusal(command)
        if reason:
            self._publish_result(bus, command.id, "rejected", reason, command.action)
            return
        if not self.config.speech_markup:
            said, removed = plain_speech(command.say)
            if removed:
                self.counts["markup_removed"] += 1
                self.log.warning("speech markup removed from a command", id=short(command.id), pieces=removed)
                command.say = said
        self._carried_out(command.id)
        self.log.info(
            "command",
            id=short(command.id),
            action=command.action,
            say=command.say,
            animation=command.animation,
            posture=command.posture,
        )
        self.link.execute(msgspec.to_builtins(command))

    def _obeyed(self, command: ActionCommand) -> bool:
        """False for a command from a service that does not serve this robot now, or one carried out before."""
        if command.service is not None:
            serving = self.owners.owner(self.robot, time.monotonic())
            if command.service != serving:
                self.counts["not_owner"] += 1
                now = time.monotonic()
                if now >= self._not_owner_logged + _SERVICE_WARNING_PERIOD_S:
                    self._not_owner_logged = now
                    self.log.warning(
                        "command from a service that does not serve this robot: dropped",
                        id=short(command.id),
                        service=short(command.service),
                        serving=serving or "none",
                        dropped=self.counts["not_owner"],
                    )
                return False
        recent = self._recent
        if command.id in recent:
            self.counts["duplicate"] += 1
            self.log.info(
                "command already carried out: dropped", id=short(command.id), dropped=self.counts["duplicate"]
            )
            return False
        if command.service is not None:
            self.owners.serving(self.robot, command.service)  # the one it obeys, for the next change
        return True

    def _hold_for_handover(self, command: ActionCommand) -> None:
        """Keep a command from a service that does not serve the robot yet, for a moment: the service
        takes the robot when the Handover reaches it, or when it sees the one serving it die, and its
        command may come before this bridge has either. Carried out if that service gets the robot
        within ``HANDOVER_HOLD_S``; dropped as soon as the service serving it acts."""
        now = time.monotonic()
        if (
            command.service is not None
            and command.service != self.owners.owner(self.robot, now)
            and command.id not in self._recent
        ):
            self._held = (command, now)

    def _handover(self, bus: Bus, payload: bytes) -> None:
        """A service handed this robot to another, at a turn boundary: the other is obeyed from now on."""
        try:
            handover = decoder_for(Handover).decode(payload)
        except (msgspec.DecodeError, msgspec.ValidationError) as exc:
            self.log.warning("hand-over not readable: ignored", error=short(str(exc), 200))
            return
        if handover.robot == self.robot:
            now = time.monotonic()
            self.owners.handed_over(self.robot, handover.previous, handover.service, now)
            self.log.info("robot handed over", service=short(handover.service), previous=short(handover.previous))
            self._carry_out_held(bus)

    def _carry_out_held(self, bus: Bus) -> None:
        """The command kept for a hand-over, once its service serves the robot (within ``HANDOVER_HOLD_S``)."""
        held = self._held
        if held is None:
            return
        now = time.monotonic()
        if now >= held[1] + HANDOVER_HOLD_S:
            self._held = None
        elif held[0].service == self.owners.owner(self.robot, now):
            self._held = None
            self.log.info("command kept for the hand-over carried out", id=short(held[0].id))
            self._act_on(bus, held[0])

    def _carried_out(self, command_id: str) -> None:
        """Remember ``command_id``: the same command coming again is not carried out twice."""
        recent = self._recent
        recent[command_id] = None
        if len(recent) > RECENT_COMMAND_IDS:
            del recent[next(iter(recent))]

    def _refusal(self, command: ActionCommand) -> str:
        """Why ``command`` is not carried out, or "" if it is."""
        if command.robot != self.robot:
            return f"command for robot {short(command.robot)!r} reached the bridge of {self.robot!r}"
        refused = self.in_use.refused.get(command.action)
        if refused:
            return f"action {short(command.action)!r} is refused by this robot's allow-lists: {refused}"
        if command.action not in self.known:
            known = sorted(self.known)
            shown = ", ".join(known[:20]) + (f", ... ({len(known)} in all)" if len(known) > 20 else "")
            return f"unknown action {short(command.action)!r} (known: {shown})"
        if not self.service_alive:
            return "no dialogue service is alive for this robot"
        if len(command.say) > self.config.max_say:
            return f"text to say is {len(command.say)} characters, more than max_say ({self.config.max_say})"
        if command.posture is not None and command.posture not in self.postures:
            return f"posture {short(command.posture)!r} is not allowed (postures: {', '.join(sorted(self.postures))})"
        if command.animation is not None and not animation_allowed(command.animation, self.config.animations):
            return f"animation {short(command.animation)!r} is not in the allowed animations"
        if not self.limit.allow():  # last: only commands that would run use up the rate
            return f"rate limited: more than {self.config.rate_limit:g} commands/s"
        return ""

    def _service(self, alive: bool) -> None:
        if alive == self.service_alive:
            return
        self.service_alive = alive
        self._service_changed = time.monotonic()
        if alive:
            self.log.info("dialogue service is up: commands accepted")
            return
        self.log.warning(
            "dialogue service lost: stopping the current action, robot to its idle posture",
            posture=self.config.idle_posture,
            token=self.service_token,
            observed=self.observed,
        )
        self.link.go_idle(self.config.idle_posture)

    async def _watch_for_service(self, bus: Bus) -> None:
        """Warn, at most once a minute, while no service has been up for this robot for ``service_wait`` s."""
        period = min(self.config.service_wait, _SERVICE_WARNING_PERIOD_S)
        while True:
            await anyio.sleep(period)
            now = time.monotonic()
            if (
                self.service_alive
                or now - self._service_changed < self.config.service_wait
                or now - self._service_warned < _SERVICE_WARNING_PERIOD_S
            ):
                continue
            self._service_warned = now
            if self.observed and not self.service_token:
                # A service subscribes to this robot's observations (one serving any
                # robot id takes a robot, and declares its token, at its first sample).
                self.log.info(
                    "a service listens for this robot but has not taken it yet: waiting for its first observation",
                    waited_s=round(now - self._service_changed, 1),
                )
                continue
            others = await anyio.to_thread.run_sync(self._services_alive, bus)
            self.log.warning(
                "no dialogue service is alive for this robot",
                robot=self.robot,
                waited_s=round(now - self._service_changed, 1),
                token=self.service_token,
                observed=self.observed,
                services_alive_for=others or "none seen",
                hint="does the service's robots list name this robot id?",
            )

    def _services_alive(self, bus: Bus) -> list[str]:
        """The robot ids (as seen in their keys) that services hold liveliness tokens for."""
        if bus.session is None:
            return []
        try:
            replies = bus.session.liveliness().get(keys.alive("*", "service"), timeout=_QUERY_TIMEOUT_S)
            seen = {keys.robot_of(str(reply.ok.key_expr)) for reply in replies if reply.ok is not None}
        except Exception:  # a closing session, or a query the router refuses: nothing to say
            return []
        return sorted(short(robot, 70) for robot in seen)


def _salvage_id(payload: bytes) -> str:
    """The ``id`` of a command that failed validation, if it has a usable one."""
    try:
        value = msgspec.json.decode(payload)
    except msgspec.DecodeError:
        return ""
    command_id = value.get("id") if isinstance(value, dict) else None
    return command_id if isinstance(command_id, str) and command_id else ""
