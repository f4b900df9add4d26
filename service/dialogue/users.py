"""Synthetic users: recordings of sessions with users drawn from a model, for learning and testing.

A synthetic user has a hidden state in every active stratum and moves as
the model says the belief update assumes: at each of its turns, each active
stratum's state steps by T[a] (a: that stratum's last action) and each of
the stratum's modalities shows a value drawn from Z[a]. The values become
the payloads a bridge would publish (a distance band, a phrase of the
vocabulary for the intent, an expression label, a touched part), sent a
fraction of a second apart so the service makes one turn of them; a turn
of the top stratum alone is opened by the user saying something when the distance
has not changed (only events and changes open a turn). A child
stratum's state is drawn from its b0 when the robot enters it.

The robot is the real fleet (``Fleet``, serving the one robot) on a simulated
clock (``Simulation``), its
bridge answers each command ("started", then "done" once the line and the
animation would have played), and the user waits for the robot to finish
and thinks a while (log-normal) before the next turn. A session ends when
the robot leaves a child stratum (the paper's "End") or after ``max_turns``.

Each session yields what a recorder would have written (every message with
its bus time) and the true state of every stratum that stepped, by turn.
"""

from __future__ import annotations

import json
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from pepper_pomdp.dialogue.fleet import Action, Fleet
from pepper_pomdp.dialogue.ids import CommandIds
from pepper_pomdp.dialogue.robot import Publish
from pepper_pomdp.dialogue.settings import DialogueSettings
from pepper_pomdp.dialogue.simulation import Arrival, Simulation, liveliness, observation
from pepper_pomdp.dialogue.simulation import result as result_of
from pepper_pomdp.errors import ConfigError
from pepper_pomdp.pomdp.model import Model, Stratum
from pepper_pomdp.pomdp.policy import Policy
from pepper_pomdp.pomdp.transitions import dense
from pepper_pomdp.schemas import ActionCommand, ActionResult, BeliefSnapshot, decoder_for, encode, keys

__all__ = ["Message", "SyntheticSession", "Timing", "simulate"]

#: One recorded message: bus time (Unix seconds), the key, the payload.
Message = tuple[float, str, bytes]


@dataclass(frozen=True, slots=True)
class Timing:
    """How long things take, in seconds."""

    think_median: float = 1.5  # the user's pause after the robot is done
    think_sigma: float = 0.5  # of the log-normal pause
    between: tuple[float, float] = (0.03, 0.12)  # between two readings of one turn
    latency: float = 0.002  # from the sender's stamp to the service's arrival
    speech_rate: float = 0.07  # seconds per character said
    animation: float = 1.5  # an animation's length
    started: float = 0.05  # the bridge's "started" after the command


@dataclass(slots=True)
class SyntheticSession:
    robot: str
    messages: list[Message] = field(default_factory=list)
    #: (turn, stratum, true state) for every stratum that stepped.
    labels: list[tuple[int, str, str]] = field(default_factory=list)
    #: User turns the service did not take as exactly one turn of the strata stepped (should be 0).
    mismatches: int = 0
    turns: int = 0


class _Vocabulary:
    """Payloads for model values: the inverse of the service's evidence mapping."""

    def __init__(self, config: DialogueSettings, model: Model) -> None:
        obs = config.observations
        self.kind = {
            obs.distance.modality: "distance",
            obs.speech.modality: "speech",
            obs.emotion.modality: "emotion",
            obs.touch.modality: "touch",
        }
        self.event = {
            spec.modality for spec in (obs.distance, obs.speech, obs.emotion, obs.touch) if spec.kind == "event"
        }
        self.phrases: dict[str, list[str]] = {}
        for phrase, intent in obs.speech.vocabulary.items():
            self.phrases.setdefault(intent, []).append(phrase)
        self.labels: dict[str, str] = {}
        for label, value in obs.emotion.labels.items():
            self.labels.setdefault(value, label)
        self.parts: dict[str, str] = {}
        for part, value in obs.touch.parts.items():
            self.parts.setdefault(value, part)
        for stratum in model.strata:
            for name, modality in stratum.modalities.items():
                if name not in self.kind:
                    raise ConfigError(f"modality {name!r} of the model has no observation type in the configuration")
                for value in modality.values:
                    self.payload(name, value, np.random.default_rng(0))  # every value can be shown

    def payload(self, modality: str, value: str, rng: np.random.Generator) -> bytes:
        kind = self.kind[modality]
        if kind == "distance":
            body: dict[str, object] = {"band": value}
        elif kind == "speech":
            phrases = self.phrases.get(value)
            if not phrases:
                raise ConfigError(f"no phrase of the vocabulary means {value!r}, so a user cannot say it")
            body = {"text": phrases[int(rng.integers(len(phrases)))]}
        elif kind == "emotion":
            body = {"label": self.labels.get(value, value)}
        else:
            part = self.parts.get(value)
            if part is None:
                raise ConfigError(f"no touch part maps to {value!r}, so a user cannot touch it")
            body = {"part": part}
        return json.dumps(body).encode()

    def prompt(self, rng: np.random.Generator) -> tuple[str, bytes] | None:
        """Something a user says or does that opens a turn and means nothing to the model's top stratum."""
        for modality, kind in self.kind.items():
            if modality in self.event and kind == "speech":
                intents = sorted(self.phrases)
                return modality, self.payload(modality, intents[int(rng.integers(len(intents)))], rng)
        return None


def _draw(rng: np.random.Generator, p: np.ndarray) -> int:
    return int(rng.choice(len(p), p=p / p.sum()))


class _User:
    """One synthetic user's hidden states, one per active stratum."""

    def __init__(self, model: Model, rng: np.random.Generator) -> None:
        self.model = model
        self.rng = rng
        top = model.top
        self.state: dict[str, int] = {top.name: _draw(rng, top.b0)}
        self.last: dict[str, int] = {top.name: 0}

    def enter(self, stratum: Stratum) -> None:
        self.state[stratum.name] = _draw(self.rng, stratum.b0)
        self.last[stratum.name] = 0

    def leave(self, stratum: Stratum) -> None:
        for child in self.model.children(stratum.name):
            self.leave(child)
        self.state.pop(stratum.name, None)
        self.last.pop(stratum.name, None)

    def step(self, stratum: Stratum) -> dict[str, str]:
        """The stratum's next state, and a value of each of its modalities."""
        a = self.last[stratum.name]
        s = _draw(self.rng, dense(stratum.T)[a, self.state[stratum.name]])
        self.state[stratum.name] = s
        return {name: m.values[_draw(self.rng, m.Z[a, s])] for name, m in stratum.modalities.items()}


def simulate(
    config: DialogueSettings,
    model: Model,
    policy: Policy,
    *,
    sessions: int,
    seed: int = 0,
    robot: str = "sim",
    start: float = 1_800_000_000.0,
    max_turns: int = 30,
    timing: Timing | None = None,
) -> Iterator[SyntheticSession]:
    """``sessions`` synthetic sessions, each with a robot id of its own (``{robot}-{n:04d}``)."""
    timing = timing or Timing()
    vocabulary = _Vocabulary(config, model)
    rng = np.random.default_rng(seed)
    clock = start
    for n in range(1, sessions + 1):
        session = _Session(config, model, policy, vocabulary, timing, rng, f"{robot}-{n:04d}", clock, max_turns)
        result = session.run()
        clock = session.now + 10.0
        yield result


class _Session:
    def __init__(
        self,
        config: DialogueSettings,
        model: Model,
        policy: Policy,
        vocabulary: _Vocabulary,
        timing: Timing,
        rng: np.random.Generator,
        robot: str,
        start: float,
        max_turns: int,
    ) -> None:
        self.model = model
        self.vocabulary = vocabulary
        self.timing = timing
        self.rng = rng
        self.robot = robot
        self.max_turns = max_turns
        self.fleet = Fleet(
            config,
            model,
            policy,
            robots=[robot],
            clock=lambda: self.sim.now,
            new_id=CommandIds(_session_prefix(robot, start)),
        )
        self.sim = Simulation(self.fleet, start=start, on_action=self._publish, on_input=self._handle)
        self.fleet.start(start)
        self.dialogue = self.fleet.robots[robot]
        self.user = _User(model, rng)
        self.out = SyntheticSession(robot)
        self._snapshots: list[BeliefSnapshot] = []
        self._commands: dict[str, float] = {}  # id -> when the robot is done
        self._shown: dict[str, str] = {}  # the last value of each state modality the user showed

    # -- the clock -------------------------------------------------------------

    @property
    def now(self) -> float:
        return self.sim.now

    def _at(self, when: float, data: tuple[str, bytes] | ActionResult) -> None:
        """At ``when``: an observation (modality, payload) reaches the service, or the bridge's result."""
        if isinstance(data, ActionResult):
            self.sim.at(when, result_of(self.robot, encode(data), when))
        else:
            modality, payload = data
            self.sim.at(when, observation(self.robot, modality, payload, when, when + self.timing.latency))

    def _advance(self, until: float) -> None:
        """Run events and the dialogue's deadlines up to ``until``."""
        self.sim.advance(until)

    def _record(self, key: str, payload: bytes) -> None:
        self.out.messages.append((self.now, key, payload))

    def _handle(self, item: Arrival) -> None:
        if item.kind != "alive":
            self._record(item.key, item.payload)

    def _publish(self, action: Action) -> None:
        if not isinstance(action, Publish):
            return  # tokens and keys: a bus's business
        p = action
        self._record(p.key, p.payload)
        channel = keys.parse(p.key).channel
        if channel == "cmd":
            # The fleet's own command, encoded from an ActionCommand: it always decodes.
            command = decoder_for(ActionCommand).decode(p.payload)
            length = self.timing.speech_rate * len(command.say) + (self.timing.animation if command.animation else 0.0)
            done = self.now + max(length, 0.3) * float(self.rng.uniform(0.9, 1.2))
            self._commands[command.id] = done
            self._at(self.now + self.timing.started, ActionResult(id=command.id, status="started"))
            self._at(done, ActionResult(id=command.id, status="done", action=command.action))
        elif channel == "state" and p.key == keys.belief(self.robot):
            self._snapshots.append(decoder_for(BeliefSnapshot).decode(p.payload))

    # -- the session -----------------------------------------------------------

    def run(self) -> SyntheticSession:
        self._record(keys.alive(self.robot, "bridge"), b'{"alive": true}')
        self.sim.at(self.now, liveliness(self.robot, True, self.now))
        self._advance(self.now)
        for _ in range(self.max_turns):
            if self._turn():
                break
        self._advance(self.now + 5.0)  # the last command's results
        self._record(keys.alive(self.robot, "bridge"), b'{"alive": false}')
        self.sim.at(self.now, liveliness(self.robot, False, self.now))
        self._advance(self.now)
        return self.out

    def _turn(self) -> bool:
        """One user turn; True when the session is over."""
        chain = self.dialogue.controller.active_strata()
        stepping = [s for s in chain if s.modalities]
        values: dict[str, str] = {}
        for stratum in stepping:
            values.update(self.user.step(stratum))
        readings = [(m, self.vocabulary.payload(m, v, self.rng)) for m, v in values.items()]
        # State readings first: one that changed opens the turn and the rest join it; an event
        # reading after them opens it otherwise. With nothing to open it, the user says something.
        state_first = sorted(readings, key=lambda r: r[0] in self.vocabulary.event)
        opens = any(m in self.vocabulary.event or self._shown.get(m) != values[m] for m, _ in readings)
        if not opens:
            prompt = self.vocabulary.prompt(self.rng)
            if prompt is not None:
                state_first.append(prompt)
        self._shown.update({m: v for m, v in values.items() if m not in self.vocabulary.event})
        before = len(self._snapshots)
        t = self.now
        for modality, payload in state_first:
            self._at(t, (modality, payload))
            t += float(self.rng.uniform(*self.timing.between))
        self._advance(t + self.dialogue.config.turns.longest_wait + 0.05)
        snapshots = self._snapshots[before:]
        self.out.turns += 1
        if not snapshots:
            self.out.mismatches += 1
            self._advance(self.now + self._think())
            return False
        snapshot = snapshots[-1]
        updated = {s.name for s in snapshot.strata if s.updated}
        # A parent that leaves its child (the paper's "End") decides before the child steps.
        left = {c.name for c in stepping if c.parent == snapshot.acting_stratum and c.exit == snapshot.action}
        if len(snapshots) != 1 or updated != {s.name for s in stepping} - left:
            self.out.mismatches += 1
        for stratum in stepping:
            if stratum.name in updated:
                self.out.labels.append((snapshot.turn, stratum.name, stratum.states[self.user.state[stratum.name]]))
        over = False
        if snapshot.acting_stratum is not None and snapshot.action is not None:
            acting = self.model.stratum(snapshot.acting_stratum)
            self.user.last[acting.name] = acting.action_index(snapshot.action)
            for child in self.model.children(acting.name):
                if snapshot.action == child.exit and child.name in self.user.state:
                    self.user.leave(child)
                    over = True
                elif snapshot.action == child.enter:
                    self.user.leave(child)
                    self.user.enter(child)
        done = self._commands.get(snapshot.command_id or "", self.now)
        self._advance(max(done, self.now) + 0.01)
        if not over:
            self._advance(self.now + self._think())
        return over

    def _think(self) -> float:
        return float(self.rng.lognormal(np.log(self.timing.think_median), self.timing.think_sigma))


def _session_prefix(robot: str, start: float) -> str:
    """A command-id prefix of its own for each synthetic session, the same for the same seed
    (and free of the robot id, so recordings renamed to another robot keep distinct ids)."""
    return f"{zlib.crc32(f'{robot}@{start!r}'.encode()):08x}"
