"""Motion: ALAnimationPlayer, ALRobotPosture and ALMotion.

- "ALAnimationPlayer API" (http://doc.aldebaran.com/2-5/naoqi/motion/alanimationplayer-api.html):
  ``run(name)`` / ``runTag(tag)`` return once the animation was played.
- "ALRobotPosture API" (http://doc.aldebaran.com/2-5/naoqi/motion/alrobotposture-api.html):
  ``goToPosture(name, speed)`` returns true once there, false for an
  unknown posture or when interrupted by ``stopMove``.
- "ALMotion API" (http://doc.aldebaran.com/2-5/naoqi/motion/almotion-api.html):
  ``wakeUp`` / ``rest`` take time, ``rest`` ends in Crouch,
  ``robotIsWakeUp``, ``setBreathEnabled``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import qi

from .common import Action, NaoqiError, Service, as_flag, as_number, as_text, naoqi

if TYPE_CHECKING:
    from .robot import Robot

__all__ = ["POSTURES", "ALAnimationPlayer", "ALMotion", "ALRobotPosture"]

POSTURES = ("Stand", "StandInit", "StandZero", "Crouch")


@qi.multiThreaded()
class ALAnimationPlayer(Service):
    _service = "ALAnimationPlayer"

    @naoqi("v", "s")
    def run(self, name: Any) -> Action:
        return play_animation(self._robot, as_text(name, "animation"))

    @naoqi("v", "s")
    def runTag(self, tag: Any) -> Action:
        return play_animation(self._robot, "tag:" + as_text(tag, "tag"))

    @naoqi("v")
    def reset(self) -> None:
        return None


@qi.multiThreaded()
class ALRobotPosture(Service):
    _service = "ALRobotPosture"

    @naoqi("b", "sf")
    def goToPosture(self, name: Any, speed: Any) -> Any:
        return go_to_posture(self._robot, name, speed)

    @naoqi("b", "sf")
    def applyPosture(self, name: Any, speed: Any) -> Any:
        return go_to_posture(self._robot, name, speed)

    @naoqi("s")
    def getPosture(self) -> str:
        return self._robot.posture

    @naoqi("[s]")
    def getPostureList(self) -> list[str]:
        return list(POSTURES)

    @naoqi("s")
    def getPostureFamily(self) -> str:
        return {"Crouch": "Crouching"}.get(self._robot.posture, "Standing")

    @naoqi("v")
    def stopMove(self) -> None:
        stop_moves(self._robot)


def play_animation(robot: Robot, name: str) -> Action:
    action = Action()
    with robot.lock:
        robot.animations[action] = name

    def finish() -> None:
        with robot.lock:
            robot.animations.pop(action, None)

    return robot.later(robot.timing.animation, action, finish)


def go_to_posture(robot: Robot, name: Any, speed: Any) -> Any:
    name, speed = as_text(name, "posture"), as_number(speed, "speed")
    if name not in POSTURES:
        return False  # NAOqi logs "Posture ... not found" and returns false
    if not 0.0 < speed <= 1.0:
        raise NaoqiError(f"speed {speed} must be in ]0, 1]")
    action = Action()
    with robot.lock:
        robot.postures_moving.add(action)
        robot.awake = True

    def finish() -> bool:
        with robot.lock:
            robot.postures_moving.discard(action)
            robot.posture = name
        return True

    return robot.later(robot.timing.posture / max(speed, 0.05), action, finish)


def stop_moves(robot: Robot) -> None:
    """Interrupt every goToPosture: they return false, as on a robot."""
    with robot.lock:
        moving = list(robot.postures_moving)
        robot.postures_moving.clear()
    for action in moving:
        action.resolve(False)


@qi.multiThreaded()
class ALMotion(Service):
    _service = "ALMotion"

    @naoqi("v")
    def wakeUp(self) -> Action:
        robot = self._robot

        def finish() -> None:
            with robot.lock:
                robot.awake = True
                if robot.posture == "Crouch":
                    robot.posture = "Stand"

        return robot.later(robot.timing.motion, Action(), finish)

    @naoqi("v")
    def rest(self) -> Action:
        robot = self._robot
        stop_moves(robot)

        def finish() -> None:
            with robot.lock:
                robot.awake = False
                robot.posture = "Crouch"

        return robot.later(robot.timing.motion, Action(), finish)

    @naoqi("b")
    def robotIsWakeUp(self) -> bool:
        return self._robot.awake

    @naoqi("v", "sb")
    def setBreathEnabled(self, chain: Any, enabled: Any) -> None:
        with self._robot.lock:
            self._robot.breath[as_text(chain, "chain")] = as_flag(enabled, "enabled")

    @naoqi("b", "s")
    def getBreathEnabled(self, chain: Any) -> bool:
        with self._robot.lock:
            return self._robot.breath.get(as_text(chain, "chain"), False)

    @naoqi("v")
    def stopMove(self) -> None:
        stop_moves(self._robot)
