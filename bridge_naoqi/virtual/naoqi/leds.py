"""ALLeds: Pepper's LEDs, as colours per group (nothing lights; every call is journaled).

As "ALLeds API" (http://doc.aldebaran.com/2-5/naoqi/sensors/alleds-api.html)
and its overview (http://doc.aldebaran.com/2-5/naoqi/sensors/alleds.html,
"Groups, short names and names") describe it:

- ``fadeRGB(name, rgb, duration)`` (``rgb`` as ``0x00RRGGBB``),
  ``fadeRGB(name, colorName, duration)`` (``"white"``, ``"red"``,
  ``"green"``, ``"blue"``, ``"yellow"``, ``"magenta"``, ``"cyan"``) and
  ``fadeRGB(name, red, green, blue, duration)`` (0-1 each) fade a LED or a
  group to the colour in ``duration`` seconds and return once it is reached
  (clients that must not wait call it with ``_async=True``);
- ``reset(name)``: the group back to its default state (the eyes' default
  colour, white here); ``on(name)`` / ``off(name)``: full / no intensity;
- ``fade(name, intensity, duration)``, ``setIntensity(name, intensity)``;
- ``listGroups()``; ``listGroup(name)``; an unknown name is an error.

Pepper's groups imitated: ``AllLeds``, ``FaceLeds`` (both eyes),
``LeftFaceLeds``, ``RightFaceLeds``, ``EarLeds``, ``LeftEarLeds``,
``RightEarLeds``, ``ChestLeds``. The state (``Robot.leds``, group ->
``0xRRGGBB``) is in ``VirtualPepper.state()["leds"]``.
"""

from __future__ import annotations

from typing import Any

import qi

from .common import Action, NaoqiError, Service, as_number, as_text, naoqi

__all__ = ["COLOUR_NAMES", "DEFAULT_COLOURS", "GROUPS", "ALLeds"]

# group -> the groups it is made of (a leaf is its own only member)
GROUPS: dict[str, tuple[str, ...]] = {
    "LeftFaceLeds": ("LeftFaceLeds",),
    "RightFaceLeds": ("RightFaceLeds",),
    "LeftEarLeds": ("LeftEarLeds",),
    "RightEarLeds": ("RightEarLeds",),
    "ChestLeds": ("ChestLeds",),
    "FaceLeds": ("LeftFaceLeds", "RightFaceLeds"),
    "EarLeds": ("LeftEarLeds", "RightEarLeds"),
    "AllLeds": ("LeftFaceLeds", "RightFaceLeds", "LeftEarLeds", "RightEarLeds", "ChestLeds"),
}
DEFAULT_COLOURS = {
    "LeftFaceLeds": 0xFFFFFF,
    "RightFaceLeds": 0xFFFFFF,
    "LeftEarLeds": 0x0000FF,
    "RightEarLeds": 0x0000FF,
    "ChestLeds": 0xFFFFFF,
}
COLOUR_NAMES = {
    "white": 0xFFFFFF,
    "red": 0xFF0000,
    "green": 0x00FF00,
    "blue": 0x0000FF,
    "yellow": 0xFFFF00,
    "magenta": 0xFF00FF,
    "cyan": 0x00FFFF,
}


def _leaves(name: Any) -> tuple[str, ...]:
    name = as_text(name, "name")
    if name not in GROUPS:
        raise NaoqiError(f'"{name}" is neither a LED nor a group of LEDs; groups: {", ".join(GROUPS)}')
    return GROUPS[name]


def _duration(value: Any) -> float:
    seconds = as_number(value, "duration")
    if seconds < 0:
        raise NaoqiError(f"duration {seconds} must be >= 0")
    return seconds


@qi.multiThreaded()
class ALLeds(Service):
    _service = "ALLeds"

    def _fade(self, leaves: tuple[str, ...], colour: int, seconds: float) -> Action:
        robot = self._robot

        def reached() -> None:
            with robot.lock:
                for leaf in leaves:
                    robot.leds[leaf] = colour

        return robot.later(seconds, Action(), reached)

    @naoqi("v", "sif")
    def fadeRGB(self, name: Any, rgb: Any, duration: Any) -> Action:
        colour = int(as_number(rgb, "rgb"))
        if not 0 <= colour <= 0xFFFFFF:
            raise NaoqiError(f"rgb {colour:#x} must be between 0x000000 and 0xFFFFFF")
        return self._fade(_leaves(name), colour, _duration(duration))

    @naoqi("v", "ssf", name="fadeRGB")
    def fadeRGB_name(self, name: Any, colour_name: Any, duration: Any) -> Action:
        colour_name = as_text(colour_name, "colorName")
        if colour_name not in COLOUR_NAMES:
            raise NaoqiError(f'unknown colour "{colour_name}"; colours: {", ".join(COLOUR_NAMES)}')
        return self._fade(_leaves(name), COLOUR_NAMES[colour_name], _duration(duration))

    @naoqi("v", "sffff", name="fadeRGB")
    def fadeRGB_channels(self, name: Any, red: Any, green: Any, blue: Any, duration: Any) -> Action:
        channels = [as_number(v, what) for v, what in ((red, "red"), (green, "green"), (blue, "blue"))]
        if not all(0.0 <= c <= 1.0 for c in channels):
            raise NaoqiError(f"red, green and blue must be between 0 and 1, got {channels}")
        r, g, b = (round(c * 255) for c in channels)
        return self._fade(_leaves(name), (r << 16) | (g << 8) | b, _duration(duration))

    @naoqi("v", "sff")
    def fade(self, name: Any, intensity: Any, duration: Any) -> Action:
        level = as_number(intensity, "intensity")
        if not 0.0 <= level <= 1.0:
            raise NaoqiError(f"intensity {level} must be between 0 and 1")
        leaves = _leaves(name)
        grey = round(level * 255)
        return self._fade(leaves, (grey << 16) | (grey << 8) | grey, _duration(duration))

    @naoqi("v", "sf")
    def setIntensity(self, name: Any, intensity: Any) -> None:
        level = as_number(intensity, "intensity")
        if not 0.0 <= level <= 1.0:
            raise NaoqiError(f"intensity {level} must be between 0 and 1")
        grey = round(level * 255)
        with self._robot.lock:
            for leaf in _leaves(name):
                self._robot.leds[leaf] = (grey << 16) | (grey << 8) | grey

    @naoqi("v", "s")
    def on(self, name: Any) -> None:
        with self._robot.lock:
            for leaf in _leaves(name):
                self._robot.leds[leaf] = 0xFFFFFF

    @naoqi("v", "s")
    def off(self, name: Any) -> None:
        with self._robot.lock:
            for leaf in _leaves(name):
                self._robot.leds[leaf] = 0x000000

    @naoqi("v", "s")
    def reset(self, name: Any) -> None:
        with self._robot.lock:
            for leaf in _leaves(name):
                self._robot.leds[leaf] = DEFAULT_COLOURS[leaf]

    @naoqi("[s]")
    def listGroups(self) -> list[str]:
        return list(GROUPS)

    @naoqi("[s]", "s")
    def listGroup(self, name: Any) -> list[str]:
        return list(_leaves(name))
