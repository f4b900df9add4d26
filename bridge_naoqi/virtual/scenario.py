"""Scenario files: a scripted user, as timed ALMemory events (no ``qi`` here).

A scenario is a TOML file with an optional ``name`` and ``description``
and a list of ``[[step]]`` tables::

    name = "hello"

    [[step]]
    at = 1.0                        # seconds after the scenario starts
    event = "WordRecognized"        # the ALMemory key
    value = ["<...> hello <...>", 0.72]
    kind = "event"                  # "event": raiseEvent (default); "data": insertData
    note = "the user says Hello"    # what the user did, for people reading the output

    [[step]]
    after = "say"                   # wait for the robot's next say to finish ...
    at = 0.5                        # ... then 0.5 s more
    event = "FrontTactilTouched"
    value = 1.0

Steps are played in file order. A step without ``after`` (or with
``after = "start"``) happens ``at`` seconds after the start; those steps
must be in time order. A step with ``after = "previous"`` happens ``at``
seconds after the step before it was played (after the start, for the
first step): a pat that follows the words it goes with, whenever they came.
A step with ``after = "say"`` (either
``ALTextToSpeech.say`` or ``ALAnimatedSpeech.say``) or
``after = "Service.method"`` waits, from the moment the previous step
happened, for the next such call of the robot to finish (at most
``timeout`` seconds, 30 by default; then it happens anyway), then ``at``
seconds more. Every time is scaled by the player's ``time_scale``.

Steps whose event is ``User/...`` are what the user does rather than what
a sensor raises; the virtual Pepper's perception turns them into NAOqi's
keys and events as a robot would (new person ids, ``PeopleDetected`` while
seen, expressions stored by ``insertData`` while the face is near,
``WordRecognized`` only for vocabulary words while the recogniser runs):
``User/Appears`` and ``User/Moves`` (metres), ``User/Face`` (five scores
``[neutral, happy, surprised, angry, sad]``), ``User/Says`` (``[phrase,
confidence]``), ``User/Leaves`` (``true``).

A value may hold the string ``"$now"``: it is replaced, when the step is
played, by the time stamp ``[seconds, microseconds]`` NAOqi puts in
``PeopleDetected``. The values of the keys the bridge reads are checked
(shape, ranges; see ``_CHECKS``) and whole numbers are turned into the
floats NAOqi sends (``1`` becomes ``1.0``).
"""

from __future__ import annotations

import math
import re
import time
from importlib import resources
from pathlib import Path
from typing import Any, Literal

import msgspec

from pepper_pomdp.errors import ConfigError

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib  # type: ignore[no-redef]

__all__ = [
    "BUILTIN_DIR",
    "Scenario",
    "ScenarioError",
    "Step",
    "builtin_scenarios",
    "expand",
    "load_scenario",
    "parse_scenario",
]

BUILTIN_DIR = "scenarios"
SAY_CALLS = (("ALTextToSpeech", "say"), ("ALAnimatedSpeech", "say"))


class ScenarioError(ConfigError):
    """A scenario that cannot be read: the message names the file, the step and what is wrong."""


class Step(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    """One thing the scripted user does: ``raiseEvent`` (or ``insertData``) of ``value`` at ``event``."""

    event: str
    value: Any
    at: float | None = None
    kind: Literal["event", "data"] = "event"
    note: str = ""
    after: str = "start"
    timeout: float = 30.0

    def waits_for(self) -> tuple[tuple[str, str], ...]:
        """The (service, method) calls an ``after`` step waits for; empty for ``after = "start"``."""
        if self.after in ("start", "previous"):
            return ()
        if self.after == "say":
            return SAY_CALLS
        service, method = self.after.split(".", 1)
        return ((service, method),)

    def describe(self) -> str:
        verb = "raiseEvent" if self.kind == "event" else "insertData"
        return f"{verb} {self.event} = {msgspec.json.encode(self.value).decode()}"


class Scenario(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    """A named list of steps (``[[step]]`` in the file)."""

    steps: list[Step] = msgspec.field(name="step")
    name: str = ""
    description: str = ""

    @property
    def duration(self) -> float:
        """The ``at`` of the last start-anchored step (scenario seconds, unscaled)."""
        times = [s.at for s in self.steps if s.after == "start" and s.at is not None]
        return max(times, default=0.0)


# --- loading ------------------------------------------------------------------


def builtin_scenarios() -> list[str]:
    """The names of the scenarios shipped in ``bridge_naoqi/virtual/scenarios``."""
    folder = resources.files(__package__).joinpath(BUILTIN_DIR)
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


def load_scenario(spec: str | Path | Scenario) -> Scenario:
    """A scenario from a built-in name (``"paper"``) or a file path."""
    if isinstance(spec, Scenario):
        return spec
    text_spec = str(spec)
    if not isinstance(spec, Path) and re.fullmatch(r"[A-Za-z0-9_-]+", text_spec):
        if text_spec in builtin_scenarios():
            resource = resources.files(__package__).joinpath(BUILTIN_DIR).joinpath(text_spec + ".toml")
            return parse_scenario(resource.read_text(encoding="utf-8"), f"{text_spec}.toml", default_name=text_spec)
    path = Path(spec)
    if not path.is_file():
        names = ", ".join(builtin_scenarios()) or "none"
        raise ScenarioError(f"{path}: no such scenario file (built-in scenarios: {names})")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(f"{path}: cannot be read: {exc}") from None
    return parse_scenario(text, str(path), default_name=path.stem)


def parse_scenario(text: str, source: str = "<scenario>", default_name: str = "") -> Scenario:
    """Decode and check a scenario's TOML text; ``source`` names it in error messages."""
    try:
        document = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: not valid TOML: {exc}") from None
    unknown = sorted(set(document) - {"name", "description", "step"})
    if unknown:
        hint = " (steps are [[step]] tables)" if "steps" in unknown else ""
        raise ScenarioError(
            f"{source}: unknown top-level field {unknown[0]!r}{hint}; expected name, description and [[step]] tables"
        )
    raw_steps = document.get("step")
    if not isinstance(raw_steps, list) or not raw_steps:
        raise ScenarioError(f"{source}: no steps; add [[step]] tables with at, event and value")
    lines = [
        text.count("\n", 0, m.start()) + 1 for m in re.finditer(r"^[ \t]*\[\[[ \t]*step[ \t]*\]\]", text, re.MULTILINE)
    ]
    for key in ("name", "description"):
        if key in document and not isinstance(document[key], str):
            raise ScenarioError(f"{source}: {key} must be a string, got {document[key]!r}")
    steps: list[Step] = []
    last_fixed: tuple[int, float] | None = None
    for index, raw in enumerate(raw_steps):
        number = index + 1
        where = f"{source}: step {number}"
        if len(lines) == len(raw_steps):
            where += f" (line {lines[index]})"
        if not isinstance(raw, dict):
            raise ScenarioError(f"{where}: a step is a table with at, event and value, got {raw!r}")
        try:
            step = msgspec.convert(raw, Step)
        except msgspec.ValidationError as exc:
            raise ScenarioError(f"{where}: {_validation_text(exc)}") from None
        step = _check_step(step, where)
        if step.after == "start":
            assert step.at is not None
            if last_fixed is not None and step.at < last_fixed[1]:
                raise ScenarioError(
                    f"{where}: at = {step.at:g} is earlier than step {last_fixed[0]} (at = {last_fixed[1]:g}); "
                    "steps timed from the start must be in time order"
                )
            last_fixed = (number, step.at)
        steps.append(step)
    return Scenario(steps=steps, name=document.get("name") or default_name, description=document.get("description", ""))


def _validation_text(exc: msgspec.ValidationError) -> str:
    message = str(exc)
    match = re.fullmatch(r"(.*) - at `\$(.*)`", message, re.DOTALL)
    text, path = (match.group(1), match.group(2).lstrip(".")) if match else (message, "")
    if text.startswith("Object missing required field"):
        return text.replace("Object missing required field", "missing field")
    if text.startswith("Object contains unknown field"):
        return (
            text.replace("Object contains unknown field", "unknown field")
            + " (a step has: at, event, value, kind, note, after, timeout)"
        )
    text = text[0].lower() + text[1:]
    text = text.replace("`float | null`", "`float`")
    if path == "kind":
        text += ' (expected "event" or "data")'
    return f"{path}: {text}" if path else text


def _check_step(step: Step, where: str) -> Step:
    if step.at is None:
        if step.after == "start":
            raise ScenarioError(f"{where}: missing field `at` (seconds after the start)")
        step.at = 0.0
    if not math.isfinite(step.at) or step.at < 0:
        raise ScenarioError(f"{where}: at = {step.at!r} must be a number of seconds >= 0")
    if not (math.isfinite(step.timeout) and step.timeout > 0):
        raise ScenarioError(f"{where}: timeout = {step.timeout!r} must be a number of seconds > 0")
    if step.after not in ("start", "previous", "say") and not re.fullmatch(r"AL[A-Za-z]+\.[A-Za-z]+", step.after):
        raise ScenarioError(
            f'{where}: after = {step.after!r}: expected "start", "previous", "say" '
            'or "Service.method" (e.g. "ALAnimationPlayer.run")'
        )
    if not step.event or step.event != step.event.strip():
        raise ScenarioError(f"{where}: event = {step.event!r} must be an ALMemory key without spaces around it")
    bad = _not_plain(step.value)
    if bad is not None:
        raise ScenarioError(
            f"{where}: {step.event}: value holds {bad!r}; only strings, numbers, "
            "booleans, arrays and tables can be sent"
        )
    for pattern, check in _CHECKS:
        if re.fullmatch(pattern, step.event):
            try:
                step.value = check(step.value)
            except ValueError as exc:
                raise ScenarioError(f"{where}: {step.event}: {exc}; got {step.value!r}") from None
            break
    return step


def _not_plain(value: Any) -> Any:
    """The first piece of ``value`` that is not JSON-like (a TOML date, say), else ``None``."""
    if isinstance(value, (str, bool, int)):
        return None
    if isinstance(value, float):
        return None if math.isfinite(value) else value
    if isinstance(value, list):
        for item in value:
            bad = _not_plain(item)
            if bad is not None:
                return bad
        return None
    if isinstance(value, dict):
        for item in value.values():
            bad = _not_plain(item)
            if bad is not None:
                return bad
        return None
    return value


# --- the values of the keys the bridge reads ------------------------------------------


def _number(value: Any, what: str, low: float | None = None, high: float | None = None) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{what} must be a number")
    if (low is not None and value < low) or (high is not None and value > high):
        bounds = f"between {low:g} and {high:g}" if high is not None else f">= {low:g}"
        raise ValueError(f"{what} must be {bounds}")
    return float(value)


def _integer(value: Any, what: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ValueError(f"{what} must be a whole number")
    return value


def _word_recognized(value: Any) -> list[Any]:
    if not isinstance(value, list) or not value or len(value) % 2:
        raise ValueError("expected [phrase, confidence, phrase2, confidence2, ...]")
    out: list[Any] = []
    for i in range(0, len(value), 2):
        if not isinstance(value[i], str):
            raise ValueError(f"item {i + 1} must be a phrase (a string)")
        out += [value[i], _number(value[i + 1], f"confidence {i // 2 + 1}", 0.0, 1.0)]
    return out


def _people_detected(value: Any) -> list[Any]:
    if value == []:
        return value
    shape = 'expected [timestamp, [[id, distance_m, pitch, yaw], ...], ...] (timestamp: "$now" or [s, us])'
    if not isinstance(value, list) or len(value) < 2 or not isinstance(value[1], list):
        raise ValueError(shape)
    stamp = value[0]
    if stamp != "$now" and not (
        isinstance(stamp, list)
        and len(stamp) == 2
        and all(isinstance(x, int) and not isinstance(x, bool) for x in stamp)
    ):
        raise ValueError('the timestamp (item 1) must be "$now" or [seconds, microseconds]')
    people = []
    for n, person in enumerate(value[1], 1):
        if not isinstance(person, list) or len(person) != 4:
            raise ValueError(f"person {n} must be [id, distance_m, pitch, yaw]")
        people.append(
            [
                _integer(person[0], f"person {n}: id"),
                _number(person[1], f"person {n}: distance", 0.0),
                _number(person[2], f"person {n}: pitch"),
                _number(person[3], f"person {n}: yaw"),
            ]
        )
    return [stamp, people, *value[2:]]


def _expressions(value: Any) -> list[float]:
    if not isinstance(value, list) or len(value) != 5:
        raise ValueError("expected 5 scores [neutral, happy, surprised, angry, sad]")
    names = ("neutral", "happy", "surprised", "angry", "sad")
    return [_number(v, name, 0.0, 1.0) for name, v in zip(names, value, strict=True)]


def _metres(value: Any) -> float:
    return _number(value, "the distance in metres", 0.0)


def _touch_changed(value: Any) -> list[Any]:
    if not isinstance(value, list) or not value:
        raise ValueError('expected [["Head/Touch/Front", true], ...]')
    for n, entry in enumerate(value, 1):
        if not (
            isinstance(entry, list) and len(entry) == 2 and isinstance(entry[0], str) and isinstance(entry[1], bool)
        ):
            raise ValueError(f"entry {n} must be [sensor name, true|false]")
    return value


def _pressed(value: Any) -> float:
    if isinstance(value, bool):
        return 1.0 if value else 0.0
    number = _number(value, "the value")
    if number not in (0.0, 1.0):
        raise ValueError("expected 1.0 (pressed) or 0.0 (released)")
    return number


def _person_id(value: Any) -> int:
    return _integer(value, "the person id")


def _id_list(value: Any) -> list[int]:
    if not isinstance(value, list):
        raise ValueError("expected a list of person ids")
    return [_integer(v, "a person id") for v in value]


def _says(value: Any) -> list[Any]:
    if not (isinstance(value, list) and len(value) == 2 and isinstance(value[0], str)):
        raise ValueError("expected [phrase, confidence]")
    return [value[0], _number(value[1], "the confidence", 0.0, 1.0)]


def _nothing(value: Any) -> Any:
    if value not in ("", [], {}, True):
        raise ValueError("this user action takes no value (write value = true)")
    return value


def _unknown_user_action(_value: Any) -> Any:
    raise ValueError("unknown user action; the user can: " + ", ".join(USER_ACTIONS))


USER_ACTIONS = ("User/Appears", "User/Moves", "User/Face", "User/Says", "User/Leaves")

_CHECKS = [
    (r"User/(Appears|Moves)", _metres),
    (r"User/Face", _expressions),
    (r"User/Says", _says),
    (r"User/Leaves", _nothing),
    (r"User/.*", _unknown_user_action),
    (r"WordRecognized", _word_recognized),
    (r"PeoplePerception/PeopleDetected", _people_detected),
    (r"PeoplePerception/Person/\d+/ExpressionProperties", _expressions),
    (r"PeoplePerception/Person/\d+/Distance", _metres),
    (r"Device/SubDeviceList/Platform/(Front|Back)/Sonar/Sensor/Value", _metres),
    (r"TouchChanged", _touch_changed),
    (
        r"(Front|Middle|Rear)TactilTouched|Hand(Left|Right)(Back|Left|Right)Touched"
        r"|(Left|Right|Back)BumperPressed",
        _pressed,
    ),
    (
        r"EngagementZones/(PersonApproached|PersonMovedAway|PersonEnteredZone[123]|PersonLeftZone[123])"
        r"|PeoplePerception/(JustArrived|JustLeft)",
        _person_id,
    ),
    (r"PeoplePerception/(PeopleList|VisiblePeopleList|NonVisiblePeopleList)", _id_list),
]


def expand(value: Any, now: float | None = None) -> Any:
    """``value`` with every ``"$now"`` replaced by ``[seconds, microseconds]`` of the wall clock."""
    if value == "$now":
        stamp = time.time() if now is None else now
        seconds = int(stamp)
        return [seconds, int(round((stamp - seconds) * 1e6)) % 1000000]
    if isinstance(value, list):
        return [expand(item, now) for item in value]
    if isinstance(value, dict):
        return {k: expand(v, now) for k, v in value.items()}
    return value
