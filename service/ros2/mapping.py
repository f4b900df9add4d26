"""Which ROS 2 topics become which observations, and which topics the service's messages go to.

The mapping is configuration (TOML, ``Ros2Config``), with defaults for ROS4HRI
(REP-155) perception and for naoqi_driver2's sensors (``DEFAULT_CONFIG``,
printed by ``pepper-pomdp ros2 --print-config``). An input names a topic
(``*`` standing for one chunk, a ROS4HRI id) and its type; the type says how
a message becomes an observation (``convert``):

| type | observation |
|---|---|
| ``hri_msgs/msg/Expression`` | emotion: the expression's name (renamed by ``[labels]``), its confidence |
| ``hri_msgs/msg/LiveSpeech`` | speech: the ``final`` text and its confidence (the service calibrates it); incremental results are skipped |
| ``hri_msgs/msg/EngagementLevel`` | distance: a band, by the ``[engagement]`` table (UNKNOWN is skipped) |
| ``hri_msgs/msg/IdsList`` | distance ``none`` when the list becomes empty: nobody is tracked any more |
| ``sensor_msgs/msg/Range`` | distance in metres, when within the sensor's range |
| ``naoqi_bridge_msgs/msg/HeadTouch`` | touch of the head (presses; releases with ``releases = true``) |
| ``naoqi_bridge_msgs/msg/HandTouch`` | touch of ``left_hand`` or ``right_hand`` |

The person's distance: REP-155 gives a person's position only as a tf frame
(``person_<id>``), not as a topic, so the adapter reads what REP-155 says of
a person on topics: ``/humans/persons/<id>/engagement_status`` (ROS4HRI's
account of a person coming to the robot and leaving it) as the paper's bands,
``/humans/persons/tracked`` for nobody there, and the robot's sonar in metres
where naoqi_driver2 publishes it.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

import msgspec

from pepper_pomdp.errors import ConfigError
from pepper_pomdp.files import Table, decode_toml, read_file
from pepper_pomdp.ros2 import rmw, types
from pepper_pomdp.schemas import (
    ActionCommand,
    ActionResult,
    BeliefSnapshot,
    DistanceObservation,
    EmotionObservation,
    Observation,
    SpeechObservation,
    TouchObservation,
    keys,
)

__all__ = [
    "CONVERTERS",
    "DEFAULT_CONFIG",
    "OUTPUT_TYPES",
    "Input",
    "Outputs",
    "Ros2Config",
    "Skip",
    "convert",
    "load_ros2_config",
    "to_ros",
]

#: The modality each input type becomes.
CONVERTERS: dict[str, str] = {
    "hri_msgs/msg/Expression": "emotion",
    "hri_msgs/msg/LiveSpeech": "speech",
    "hri_msgs/msg/EngagementLevel": "distance",
    "hri_msgs/msg/IdsList": "distance",
    "sensor_msgs/msg/Range": "distance",
    "naoqi_bridge_msgs/msg/HeadTouch": "touch",
    "naoqi_bridge_msgs/msg/HandTouch": "touch",
}
#: What each output topic carries: the service's key (by its channel) and the ROS 2 type.
OUTPUT_TYPES: dict[str, str] = {
    "commands": "pepper_pomdp_msgs/msg/ActionCommand",
    "results": "pepper_pomdp_msgs/msg/ActionResult",
    "beliefs": "pepper_pomdp_msgs/msg/BeliefSnapshot",
    "decisions": "std_msgs/msg/String",
}

TopicName = Annotated[str, msgspec.Meta(min_length=1, max_length=256)]


class Input(Table):
    """One ROS 2 topic the adapter subscribes to."""

    topic: TopicName
    type: str
    #: Seconds between two observations taken from this topic (the rest are skipped): for sensors
    #: that publish at a fixed rate, such as a sonar at 10 Hz.
    min_interval: Annotated[float, msgspec.Meta(ge=0.0)] = 0.0
    #: Touch: also pass releases on (``pressed = false``).
    releases: bool = False


class Outputs(Table):
    """The topics the adapter publishes the service's messages on ("" for none), under ``namespace``."""

    commands: str = "pepper/action"
    results: str = "pepper/action_result"
    beliefs: str = "pepper/belief"
    decisions: str = "pepper/decision"


class Ros2Config(Table):
    """The adapter's configuration (``pepper-pomdp ros2 --config FILE``)."""

    #: The service's robot id that these topics are about.
    robot: str = "r1"
    #: ROS_DOMAIN_ID; when left out, the environment's ROS_DOMAIN_ID, else 0.
    domain: Annotated[int, msgspec.Meta(ge=0, le=232)] | None = None
    #: The adapter node's namespace; relative topic names go under it.
    namespace: str = ""
    node: str = "pepper_pomdp"
    #: A CDR payload larger than this is refused (bytes).
    max_payload: Annotated[int, msgspec.Meta(ge=64, le=16 * 2**20)] = 64 * 1024
    #: Concrete topics (one per ROS4HRI id) the adapter keeps track of; beyond, new ones are refused.
    max_topics: Annotated[int, msgspec.Meta(ge=1, le=100_000)] = 1000
    outputs: Outputs = msgspec.field(default_factory=Outputs)
    inputs: list[Input] = msgspec.field(default_factory=list)
    #: hri_msgs expression names → the service's emotion labels (a name not listed is passed as it is).
    labels: dict[str, str] = msgspec.field(default_factory=dict)
    #: EngagementLevel's levels (by constant name) → distance bands; a level not listed is skipped.
    engagement: dict[str, str] = msgspec.field(default_factory=dict)

    def __post_init__(self) -> None:
        for item in self.inputs:
            if item.type not in CONVERTERS:
                raise ValueError(
                    f"input {item.topic}: type {item.type!r} is not one the adapter reads ({', '.join(CONVERTERS)})"
                )
        levels = {"UNKNOWN", "DISENGAGED", "ENGAGING", "ENGAGED", "DISENGAGING"}
        for level in self.engagement:
            if level not in levels:
                raise ValueError(
                    f"engagement: {level!r} is not a level of hri_msgs/msg/EngagementLevel "
                    f"({', '.join(sorted(levels))})"
                )


DEFAULT_CONFIG = """\
# pepper-pomdp ros2: which ROS 2 topics become observations of a robot, and
# where the service's commands, results and beliefs are published.

robot = "r1"            # the service's robot id these topics are about
# domain = 0            # ROS_DOMAIN_ID (default: the environment's, else 0)
namespace = ""          # the adapter node's namespace, e.g. "/pepper1"
node = "pepper_pomdp"   # the adapter node's name
max_payload = 65536     # bytes: a larger CDR payload is refused
max_topics = 1000       # concrete topics (one per person, face or voice id) tracked at most

[outputs]               # relative to namespace; "" publishes nothing there
commands = "pepper/action"          # pepper_pomdp_msgs/msg/ActionCommand
results = "pepper/action_result"    # pepper_pomdp_msgs/msg/ActionResult
beliefs = "pepper/belief"           # pepper_pomdp_msgs/msg/BeliefSnapshot
decisions = "pepper/decision"       # std_msgs/msg/String: the chosen action's name

# ROS4HRI (REP-155): '*' is one id (a face, a voice, a person).
[[inputs]]
topic = "/humans/faces/*/expression"
type = "hri_msgs/msg/Expression"

[[inputs]]
topic = "/humans/voices/*/speech"
type = "hri_msgs/msg/LiveSpeech"

[[inputs]]
topic = "/humans/persons/*/engagement_status"
type = "hri_msgs/msg/EngagementLevel"

[[inputs]]
topic = "/humans/persons/tracked"
type = "hri_msgs/msg/IdsList"

# naoqi_driver2 (its node publishes at the root of the graph unless remapped).
[[inputs]]
topic = "/sonar/front"
type = "sensor_msgs/msg/Range"
min_interval = 0.5      # the sonar publishes at 10 Hz

[[inputs]]
topic = "/head_touch"
type = "naoqi_bridge_msgs/msg/HeadTouch"

[[inputs]]
topic = "/hand_touch"
type = "naoqi_bridge_msgs/msg/HandTouch"

[labels]                # hri_msgs expressions -> the model's emotion labels
furious = "angry"
annoyed = "angry"
amazed = "surprised"
excited = "happy"

[engagement]            # hri_msgs/msg/EngagementLevel -> distance bands (UNKNOWN: skipped)
DISENGAGED = "far"
ENGAGING = "far"
ENGAGED = "near"
DISENGAGING = "far"
"""


def load_ros2_config(path: str | None) -> Ros2Config:
    """The configuration in ``path``, or the defaults; ``ConfigError`` naming what is wrong."""
    if path is None:
        text: str | bytes = DEFAULT_CONFIG
        source = "the default ROS 2 mapping"
    else:
        text = read_file(path, "ROS 2 mapping", ConfigError)
        source = path
    config = decode_toml(text, Ros2Config, source, ConfigError)
    try:
        keys.check_robot_id(config.robot)
        rmw.check_namespace(config.namespace)
        rmw.check_node_name(config.node)
        for item in config.inputs:
            rmw.qualify(item.topic, config.namespace)
        for topic in msgspec.structs.asdict(config.outputs).values():
            if topic:
                rmw.qualify(topic, config.namespace)
    except ValueError as exc:
        raise ConfigError(f"{source}: {exc}") from None
    return config


# --- in: ROS 2 messages to observations ---------------------------------------------------------


class Skip(Exception):
    """A control-flow signal: the message is valid but says nothing to pass on (not an error)."""


_ENGAGEMENT = {0: "UNKNOWN", 1: "DISENGAGED", 2: "ENGAGING", 3: "ENGAGED", 4: "DISENGAGING"}
_HEAD = {0: "front", 1: "middle", 2: "rear", 3: "rear"}  # naoqi_driver2 numbers its keys from 0
_HANDS = {
    0: ("right_hand", "back"),
    1: ("right_hand", "left"),
    2: ("right_hand", "right"),
    3: ("left_hand", "back"),
    4: ("left_hand", "left"),
    5: ("left_hand", "right"),
}


def _probability(value: float, what: str) -> float:
    if not math.isfinite(value) or not 0.0 <= value <= 1.0:
        raise ValueError(f"{what} {value!r} is not a probability")
    return float(value)


def _stamp(header: Any) -> float | None:
    seconds = header.stamp.sec + header.stamp.nanosec * 1e-9
    return seconds if seconds > 0 else None


class Converter:
    """Per input: the state some conversions need (the last time passed on, who is tracked)."""

    def __init__(self, item: Input, config: Ros2Config) -> None:
        self.item = item
        self.config = config
        self.modality = CONVERTERS[item.type]
        self._last: float | None = None
        self._tracked: bool | None = None

    def convert(self, msg: Any, now: float) -> Observation:
        """The observation ``msg`` makes; ``Skip`` for none, ValueError for a message that cannot be one."""
        observation = convert(self.item.type, msg, self.config, self.item)
        if self.item.type == "hri_msgs/msg/IdsList":
            # Only the moment the last person goes: not every empty list, nor one before anybody came.
            tracked, before = bool(msg.ids), self._tracked
            self._tracked = tracked
            if tracked or before is not True:
                raise Skip
        if self.item.min_interval:
            if self._last is not None and now - self._last < self.item.min_interval:
                raise Skip
            self._last = now
        return observation


def convert(type_name: str, msg: Any, config: Ros2Config, item: Input | None = None) -> Observation:
    """The observation one ROS 2 message makes (see the module's table)."""
    if type_name == "hri_msgs/msg/Expression":
        label = msg.expression.strip().lower()
        if not label:
            raise Skip
        confidence = _probability(msg.confidence, "confidence") if msg.confidence else 1.0
        return EmotionObservation(
            label=config.labels.get(label, label), confidence=confidence, stamp=_stamp(msg.header)
        )
    if type_name == "hri_msgs/msg/LiveSpeech":
        text = msg.final.strip()
        if not text:
            raise Skip  # an incremental result: the final one follows
        return SpeechObservation(
            text=text, confidence=_probability(msg.confidence, "confidence"), stamp=_stamp(msg.header)
        )
    if type_name == "hri_msgs/msg/EngagementLevel":
        level = _ENGAGEMENT.get(msg.level)
        if level is None:
            raise ValueError(f"level {msg.level} is not one of EngagementLevel's")
        band = config.engagement.get(level)
        if band is None:
            raise Skip
        return DistanceObservation(band=band, sensor="engagement", stamp=_stamp(msg.header))
    if type_name == "hri_msgs/msg/IdsList":
        return DistanceObservation(band="none", sensor="tracked", stamp=_stamp(msg.header))
    if type_name == "sensor_msgs/msg/Range":
        metres = float(msg.range)
        if not math.isfinite(metres) or not msg.min_range <= metres <= msg.max_range:
            raise Skip  # out of the sensor's range: no reading
        return DistanceObservation(metres=metres, sensor=msg.header.frame_id[:80] or "range", stamp=_stamp(msg.header))
    if type_name == "naoqi_bridge_msgs/msg/HeadTouch":
        if msg.state not in (0, 1):
            raise ValueError(f"state {msg.state} is neither pressed (1) nor released (0)")
        if not msg.state and not (item and item.releases):
            raise Skip
        return TouchObservation(part="head", pressed=bool(msg.state), sensor=_HEAD.get(msg.button, str(msg.button)))
    if type_name == "naoqi_bridge_msgs/msg/HandTouch":
        if msg.state not in (0, 1) or msg.hand not in _HANDS:
            raise ValueError(f"hand {msg.hand}, state {msg.state}: not a HandTouch's")
        if not msg.state and not (item and item.releases):
            raise Skip
        part, sensor = _HANDS[msg.hand]
        return TouchObservation(part=part, pressed=bool(msg.state), sensor=sensor)
    raise types.UnknownTypeError(f"no observation is made from a {type_name}")


# --- out: the service's messages to ROS 2 messages ----------------------------------------------


def _header(stamp: float | None, now: float) -> Any:
    seconds = stamp if stamp is not None else now
    sec = int(seconds)
    time = types.message("builtin_interfaces/msg/Time", sec=sec, nanosec=min(int((seconds - sec) * 1e9), 999_999_999))
    return types.message("std_msgs/msg/Header", stamp=time, frame_id="")


def _nan(value: float | None) -> float:
    return math.nan if value is None else float(value)


def to_ros(output: str, message: msgspec.Struct, now: float) -> Any:
    """The ROS 2 message of ``output`` (a field of ``Outputs``) for one of the service's messages."""
    import numpy as np

    if output == "commands" and isinstance(message, ActionCommand):
        return types.message(
            OUTPUT_TYPES[output],
            header=_header(message.stamp, now),
            id=message.id,
            robot=message.robot,
            turn=min(message.turn, 2**32 - 1),
            stratum=message.stratum,
            action=message.action,
            say=message.say,
            animation=message.animation or "",
            posture=message.posture or "",
            timeout=message.timeout or 0.0,
        )
    if output == "decisions" and isinstance(message, ActionCommand):
        return types.message(OUTPUT_TYPES[output], data=message.action)
    if output == "results" and isinstance(message, ActionResult):
        return types.message(
            OUTPUT_TYPES[output],
            header=_header(message.stamp, now),
            id=message.id,
            status=message.status,
            reason=message.reason,
            action=message.action or "",
        )
    if output == "beliefs" and isinstance(message, BeliefSnapshot):
        strata = [
            types.message(
                "pepper_pomdp_msgs/msg/StratumBelief",
                name=s.name,
                states=list(s.belief),
                probabilities=np.array(list(s.belief.values()), dtype=np.float64),
                active=s.active,
                updated=s.updated,
                action=s.action or "",
                value=_nan(s.value),
                impossible=s.impossible,
                runner_up=s.runner_up or "",
                runner_up_value=_nan(s.runner_up_value),
            )
            for s in message.strata
        ]
        evidence = [
            types.message(
                "diagnostic_msgs/msg/KeyValue",
                key=modality,
                value=value if isinstance(value, str) else msgspec.json.encode(value).decode(),
            )
            for modality, value in message.evidence.items()
        ]
        return types.message(
            OUTPUT_TYPES[output],
            header=_header(message.stamp, now),
            robot=message.robot,
            turn=min(message.turn, 2**32 - 1),
            strata=strata,
            action=message.action or "",
            acting_stratum=message.acting_stratum or "",
            value=_nan(message.value),
            command_id=message.command_id or "",
            evidence=evidence,
        )
    raise TypeError(f"no {output} message from a {type(message).__name__}")


#: The service's keys each output follows, by channel, and the message type on them.
SOURCES: dict[str, tuple[Literal["cmd", "evt", "state"], type[msgspec.Struct]]] = {
    "commands": ("cmd", ActionCommand),
    "decisions": ("cmd", ActionCommand),
    "results": ("evt", ActionResult),
    "beliefs": ("state", BeliefSnapshot),
}
