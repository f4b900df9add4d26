"""The NAOqi 2.5 services of the virtual Pepper, as ``qi`` objects, one module per NAOqi family.

- ``memory``: ALMemory (data kept apart from events);
- ``speech``: ALTextToSpeech, ALAnimatedSpeech, ALSpeechRecognition;
- ``motion``: ALAnimationPlayer, ALRobotPosture, ALMotion;
- ``perception``: ALPeoplePerception, ALFaceCharacteristics, ALSonar, and the
  people in front of the robot;
- ``life``: ALAutonomousLife, ALBasicAwareness, ALDialog;
- ``leds``: ALLeds;
- ``common``: the method decorator, errors and argument checks they share;
  ``robot``: the state they share.

Each module's docstring says which NAOqi behaviour it imitates and which page
of the NAOqi 2.5 documentation says so.
"""

from __future__ import annotations

from .common import Action, NaoqiError, Service, failed
from .leds import ALLeds
from .life import ALAutonomousLife, ALBasicAwareness, ALDialog
from .memory import ALMemory, MemoryStore
from .motion import ALAnimationPlayer, ALMotion, ALRobotPosture
from .perception import ALFaceCharacteristics, ALPeoplePerception, ALSonar
from .robot import ASR_FAULTS, DEFAULT_TIMING, Robot, Timing
from .speech import ALAnimatedSpeech, ALSpeechRecognition, ALTextToSpeech, speech_text

__all__ = [
    "ASR_FAULTS",
    "DEFAULT_TIMING",
    "SERVICE_CLASSES",
    "Action",
    "MemoryStore",
    "NaoqiError",
    "Robot",
    "Timing",
    "failed",
    "speech_text",
]

SERVICE_CLASSES: tuple[type[Service], ...] = (
    ALMemory,
    ALTextToSpeech,
    ALAnimatedSpeech,
    ALAnimationPlayer,
    ALRobotPosture,
    ALMotion,
    ALSpeechRecognition,
    ALSonar,
    ALFaceCharacteristics,
    ALPeoplePerception,
    ALAutonomousLife,
    ALBasicAwareness,
    ALDialog,
    ALLeds,
)
