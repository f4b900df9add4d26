"""Autonomous life: ALAutonomousLife, ALBasicAwareness and ALDialog (state only; nothing moves).

- "ALAutonomousLife API" (http://doc.aldebaran.com/2-5/naoqi/core/autonomouslife-api.html):
  ``getState`` / ``setState`` over solitary, interactive, disabled and
  safeguard; autonomous abilities on by default. With
  ``Robot.autonomous_dialog`` (a Pepper as it comes, Autonomous Life on),
  its dialogue runs in the solitary and interactive states: "Interacting
  with Pepper" (Aldebaran's support pages; "Prerequisite: Autonomous Life:
  ON") has Pepper understand a few words ("Pepper", "Hello") even before it
  has seen anybody, and chat once engaged. Setting the state to
  ``disabled`` (or ``safeguard``) stops it, and so frees the recogniser.
- "ALDialog API" (http://doc.aldebaran.com/2-5/naoqi/interaction/dialog/aldialog-api.html):
  ``subscribe(name)`` / ``unsubscribe(name)`` start and stop the dialogue
  engine, which then uses ALSpeechRecognition (see ``speech``);
  ``getSubscribersInfo``, ``getActivatedTopics``, ``setLanguage`` / ``getLanguage``.
- "ALBasicAwareness API" (http://doc.aldebaran.com/2-5/naoqi/interaction/basicawareness-api.html):
  enabled by default, engagement mode "Unengaged".
"""

from __future__ import annotations

from typing import Any

import qi

from .common import NaoqiError, Service, as_flag, as_text, naoqi

__all__ = ["ALAutonomousLife", "ALBasicAwareness", "ALDialog"]

LIFE_STATES = ("solitary", "interactive", "disabled", "safeguard")


@qi.multiThreaded()
class ALAutonomousLife(Service):
    _service = "ALAutonomousLife"

    @naoqi("s")
    def getState(self) -> str:
        return self._robot.life_state

    @naoqi("v", "s")
    def setState(self, state: Any) -> None:
        state = as_text(state, "state")
        if state not in LIFE_STATES:
            raise NaoqiError(f'"{state}" is not a state; states: {", ".join(LIFE_STATES)}')
        with self._robot.lock:
            self._robot.life_state = state
        self._robot.life_changed()
        self._robot.memory.put("AutonomousLife/State", state, True)

    @naoqi("v", "sb")
    def setAutonomousAbilityEnabled(self, ability: Any, enabled: Any) -> None:
        with self._robot.lock:
            self._robot.life_abilities[as_text(ability, "ability")] = as_flag(enabled, "enabled")

    @naoqi("b", "s")
    def getAutonomousAbilityEnabled(self, ability: Any) -> bool:
        with self._robot.lock:
            return self._robot.life_abilities.get(as_text(ability, "ability"), True)


@qi.multiThreaded()
class ALBasicAwareness(Service):
    _service = "ALBasicAwareness"

    @naoqi("v", "b")
    def setEnabled(self, enabled: Any) -> None:
        with self._robot.lock:
            self._robot.awareness = as_flag(enabled, "enabled")

    @naoqi("b")
    def isEnabled(self) -> bool:
        return self._robot.awareness

    @naoqi("v")
    def startAwareness(self) -> None:
        with self._robot.lock:
            self._robot.awareness = True

    @naoqi("v")
    def stopAwareness(self) -> None:
        with self._robot.lock:
            self._robot.awareness = False

    @naoqi("b")
    def isAwarenessRunning(self) -> bool:
        return self._robot.awareness

    @naoqi("v", "s")
    def setEngagementMode(self, mode: Any) -> None:
        with self._robot.lock:
            self._robot.engagement_mode = as_text(mode, "mode")

    @naoqi("s")
    def getEngagementMode(self) -> str:
        return self._robot.engagement_mode


@qi.multiThreaded()
class ALDialog(Service):
    _service = "ALDialog"

    @naoqi("v", "s")
    def subscribe(self, name: Any) -> None:
        robot = self._robot
        with robot.lock:
            robot.dialog_subscribers.add(as_text(name, "name"))
            robot.dialog_changed()

    @naoqi("v", "s")
    def unsubscribe(self, name: Any) -> None:
        robot = self._robot
        with robot.lock:
            robot.dialog_subscribers.discard(as_text(name, "name"))
            robot.dialog_changed()

    @naoqi("m")
    def getSubscribersInfo(self) -> list[list[Any]]:
        with self._robot.lock:
            return [[name, 0, 0.0] for name in sorted(self._robot.dialog_subscribers)]

    @naoqi("[s]")
    def getActivatedTopics(self) -> list[str]:
        with self._robot.lock:
            return ["basic_channel"] if self._robot.dialog_subscribers else []

    @naoqi("v", "s")
    def setLanguage(self, language: Any) -> None:
        with self._robot.lock:
            self._robot.asr_language = as_text(language, "language")

    @naoqi("s")
    def getLanguage(self) -> str:
        return self._robot.asr_language
