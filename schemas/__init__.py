"""Message definitions shared by the service and the bridge (msgspec Structs).

Every payload on the bus is JSON described by one of these Structs; they are
the single source for encoding, decoding and validation on both sides. The
JSON Schema files beside this module are generated from them
(``python -m pepper_pomdp.schemas.generate``).
"""

from . import keys
from .catalogue import ActionSpec, Catalogue, make_catalogue
from .messages import (
    MODALITIES,
    OBSERVATION_TYPES,
    ActionCommand,
    ActionResult,
    BeliefSnapshot,
    BridgeHealth,
    DistanceObservation,
    EmotionObservation,
    ExpressionScores,
    Handover,
    Liveliness,
    Message,
    Observation,
    RobotHealth,
    ServiceHealth,
    SpeechObservation,
    StratumBelief,
    TouchObservation,
    decode_observation,
    decoder_for,
    encode,
)

__all__ = [
    "MODALITIES",
    "OBSERVATION_TYPES",
    "ActionCommand",
    "ActionResult",
    "ActionSpec",
    "BeliefSnapshot",
    "BridgeHealth",
    "Catalogue",
    "DistanceObservation",
    "EmotionObservation",
    "ExpressionScores",
    "Handover",
    "Liveliness",
    "Message",
    "Observation",
    "RobotHealth",
    "ServiceHealth",
    "SpeechObservation",
    "StratumBelief",
    "TouchObservation",
    "decode_observation",
    "decoder_for",
    "encode",
    "keys",
    "make_catalogue",
]
