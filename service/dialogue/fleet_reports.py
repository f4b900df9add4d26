"""What the fleet says about itself: refusals counted and logged, health messages, figures for the metrics.

Mixed into ``Fleet`` (``dialogue.fleet``): the inputs no robot took, counted by
reason and logged once per reason per ``limits.log_interval``; invalid keys
logged once per key per minute; overflow drops counted per robot and logged as
one line for them all; each robot's ``RobotHealth`` and the fleet's
``ServiceHealth`` when they changed, at most once per ``limits.health_interval``.
"""

from __future__ import annotations

import hashlib
from collections import defaultdict
from collections.abc import Callable, Mapping

import structlog

from pepper_pomdp.dialogue.actions import Action, Publish
from pepper_pomdp.dialogue.robot import RobotDialogue
from pepper_pomdp.dialogue.settings import DialogueSettings, LimitSpec
from pepper_pomdp.schemas import RobotHealth, ServiceHealth, encode, keys

__all__ = ["INVALID_KEYS_REMEMBERED", "FleetReports"]

log = structlog.get_logger("pepper_pomdp.service")

#: Invalid keys remembered for "once per key per minute"; beyond, they are only counted.
INVALID_KEYS_REMEMBERED = 4096


class FleetReports:
    """Mixed into ``Fleet``: its refusals, health and figures (see the module)."""

    # What the fleet provides.
    robots: dict[str, RobotDialogue]
    listed: frozenset[str]
    any_robot: bool
    limits: LimitSpec
    config: DialogueSettings
    clock: Callable[[], float]
    refused: dict[str, int]
    evicted: int
    expired: int
    _bridges: dict[str, None]
    _waiting: dict[str, float]
    _service_id: str
    _service_health_key: str | None

    def _init_reports(self) -> None:
        self._invalid_logged: dict[str, float] = {}
        self._refusal_logged: dict[str, float] = {}
        self._overflow_since = 0
        self._overflow_robots: set[str] = set()
        self._health_sent: dict[str, tuple[int, float]] = {}
        self._service_sent: tuple[tuple[int, ...], float] = ((), float("-inf"))

    # -- what the fleet is, for health and metrics -------------------------------

    @property
    def waiting(self) -> int:
        """Robots heard in the last ``WAITING_MEMORY`` seconds, or with a bridge up, not served."""
        return len(self._waiting.keys() | self._bridges.keys())

    @property
    def bridged(self) -> int:
        return sum(1 for r in self.robots.values() if r.bridge_alive)

    def dropped(self) -> dict[str, int]:
        """Drops summed over every robot served, by cause."""
        total: dict[str, int] = defaultdict(int)
        for robot in self.robots.values():
            for cause, n in robot.drops.counts.items():
                total[cause] += n
        return dict(total)

    def service_health(self) -> ServiceHealth:
        return ServiceHealth(
            service=self._service_id or "-",
            served=len(self.robots),
            listed=len(self.listed),
            bridged=self.bridged,
            cap=self.limits.robots if self.any_robot else 0,
            waiting=self.waiting,
            refused=dict(self.refused),
            evicted=self.evicted,
            expired=self.expired,
            stamp=self.clock(),
        )

    # -- refusals ----------------------------------------------------------------

    def _refuse(self, reason: str, now: float, **why: object) -> None:
        """Count an input no robot takes; one log line per reason per ``limits.log_interval``."""
        self.refused[reason] += 1
        last = self._refusal_logged.get(reason)
        if last is None or now >= last + self.limits.log_interval:
            self._refusal_logged[reason] = now
            log.warning(
                f"input refused: {reason.replace('_', ' ')}",
                reason=reason,
                total=self.refused[reason],
                **why,
            )

    def _invalid_key(self, key: str, now: float) -> None:
        self.refused["invalid_key"] += 1
        shown = key if len(key) <= 120 else key[:117] + "..."
        memo = hashlib.blake2b(key.encode(errors="replace"), digest_size=16).hexdigest()
        last = self._invalid_logged.get(memo)
        if last is not None and now < last + 60.0:
            return
        if last is None and len(self._invalid_logged) >= INVALID_KEYS_REMEMBERED:
            self._invalid_logged = {k: t for k, t in self._invalid_logged.items() if now < t + 60.0}
            if len(self._invalid_logged) >= INVALID_KEYS_REMEMBERED:
                return  # a flood of distinct keys: counted, not each logged
        self._invalid_logged[memo] = now
        log.warning(
            "sample on a key with no valid robot id: ignored",
            key=shown,
            total=self.refused["invalid_key"],
        )

    def _count_overflow(self, counts: Mapping[str, int], now: float) -> None:
        """Overflow drops, counted per robot; logged as one line for them all per ``log_interval``.

        An overload is the service's, not a robot's: a thousand robots behind one
        full queue make one line, not a thousand.
        """
        for robot_id, n in counts.items():
            robot = self.robots.get(robot_id)
            if robot is not None:
                robot.drops.note("overflow", now, n)
                self._overflow_since += n
                self._overflow_robots.add(robot_id)
            else:
                self.refused["overflow"] += n
        last = self._refusal_logged.get("overflow drops")
        if self._overflow_since and (last is None or now >= last + self.limits.log_interval):
            self._refusal_logged["overflow drops"] = now
            log.warning(
                "input dropped: overflow",
                cause="overflow",
                dropped=self._overflow_since,
                robots=len(self._overflow_robots),
                example=min(self._overflow_robots),
                queue_size=self.config.turns.queue_size,
            )
            self._overflow_since, self._overflow_robots = 0, set()

    # -- health ------------------------------------------------------------------

    def _health(self, now: float, out: list[Action]) -> None:
        """Each robot's counters when they changed, and the fleet's, at most once per ``health_interval``."""
        interval = self.limits.health_interval
        for robot_id, robot in self.robots.items():
            version = robot.drops.version + robot.counts["lost"]
            sent = self._health_sent.get(robot_id, (0, float("-inf")))
            if sent[0] == version or now < sent[1] + interval:
                continue  # nothing new to say (a robot that never dropped anything says nothing)
            self._health_sent[robot_id] = (version, now)
            health = RobotHealth(
                robot=robot_id,
                dropped=dict(robot.drops.counts),
                observations=robot.counts["observations"],
                commands=robot.counts["commands"],
                lost=robot.counts["lost"],
                bridge_alive=robot.bridge_alive,
                stamp=self.clock(),
            )
            out.append(Publish(keys.health(robot_id), encode(health)))
        if self._service_health_key is None:
            return
        state = (
            len(self.robots),
            self.bridged,
            self.waiting,
            *self.refused.values(),
            self.evicted,
            self.expired,
        )
        sent_state, sent_at = self._service_sent
        if state != sent_state and now >= sent_at + interval:
            self._service_sent = (state, now)
            out.append(Publish(self._service_health_key, encode(self.service_health())))
