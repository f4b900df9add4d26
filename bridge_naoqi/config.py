"""The bridge's configuration (bus side, Python 3): one TOML file, a default for everything.

Example::

    robot = "pepper"                       # the robot's id on the bus
    robot_url = "tcp://192.168.1.20:9559"  # NAOqi 2.5 (in-process qi)
    robot_side = ""                        # or HOST:PORT of `python -m bridge_naoqi.robot --listen`
    idle_posture = "Stand"                 # where the robot goes when the service is lost

    # What a command may make the robot do (see "The robot defends itself" below).
    max_say = 300                          # characters of text to say; longer commands are refused
    speech_markup = false                  # true: pass ^start(...), \\pau=500\\ ... on to NAOqi
    postures = ["Stand", "StandInit", "StandZero", "Crouch"]
    animations = ["animations/Stand/*"]    # exact paths, or patterns with * (which also matches /)
    rate_limit = 5.0                       # commands per second, with a burst of `burst`
    burst = 10
    max_command_bytes = 65536              # a bigger command is refused unread

    service_wait = 10.0                    # warn when no service is alive for this robot this long

    [robot_settings]                       # any setting of bridge_naoqi.robot.config.RobotConfig
    sonar = true
    watchdog_timeout_s = 1.0

    [zenoh]
    connect = ["tcp/127.0.0.1:7447"]

What the robot hears and which actions there are come from the dialogue
service: the bridge fetches the service's catalogue
(``pepper/{robot}/cfg/catalogue``: its vocabulary and its actions' lines,
animations and postures) when it starts, when a service for its robot
appears and when the service announces a new one, and uses the shipped
defaults (``pepper_pomdp.schemas.catalogue``) until one comes. So this file
has no vocabulary and no list of actions: change them in the service's
configuration only.

The robot defends itself: whoever can publish on ``pepper/{robot}/cmd/action``
(see deploy/README.md, "Who can command a robot"), or answer the catalogue
query, can make it do only what this file allows: an action of the
catalogue whose animation and posture these allow-lists allow (an action
they refuse is reported once, by name, in the log and on
``pepper/{robot}/state/bridge``, and commands for it are rejected), a text of
at most ``max_say`` characters with NAOqi's animation and speech markup
removed (``^start(...)``, ``^run(...)``, ``\\pau=500\\``, ``\\rspd=50\\``, ...)
unless ``speech_markup`` is true, a posture of ``postures``, an animation
that one of ``animations`` matches, at most ``rate_limit`` commands a second.

``animations`` allows, by default, every stock animation for a standing
Pepper (``animations/Stand/*``): the postures a dialogue holds are standing
ones, NAOqi ships these animations tuned to keep the standing robot balanced
and in place, and a new action can then use any of them (e.g.
``animations/Stand/Gestures/Hey_3``) by a change to the service's
configuration alone. Left out: the animations for other postures (``Sit``,
``SitOnPod``: played from standing they fight the posture) and any installed
behaviour or application path, which can run arbitrary code on the robot
(a Choregraphe behaviour may call any module). A path with ``..`` never
matches. List exact paths to allow fewer.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Annotated, Any

import msgspec

from pepper_pomdp.errors import ConfigError
from pepper_pomdp.files import decode_toml, read_file
from pepper_pomdp.runtime.logs import LogSpec
from pepper_pomdp.runtime.zenoh_config import ZenohSpec
from pepper_pomdp.schemas import keys

__all__ = ["BridgeConfig", "load_bridge_config", "require_qi"]

#: Settings the bridge no longer has, and where they live now.
_MOVED = {
    "known_actions": "the dialogue service now provides the actions (its [actions] tables); to keep an "
    "action off this robot, leave its animation or posture out of animations/postures",
    "vocabulary": "the dialogue service now provides the vocabulary (its [observations.speech] vocabulary)",
}


def require_qi(what: str) -> None:
    """Refuse clearly when libqi's Python package is not installed.

    Loading libqi here, its log level is set first: errors only, unless
    ``QI_LOG_LEVEL`` says otherwise.
    """
    os.environ.setdefault("QI_LOG_LEVEL", "error")
    try:
        import qi  # noqa: F401
    except ImportError:
        raise ConfigError(f"{what} needs the qi package (libqi): pip install 'pepper-pomdp[robot]'") from None


def _animations() -> list[str]:
    # Every stock animation for a standing Pepper: see "animations" above.
    return ["animations/Stand/*"]


def _postures() -> list[str]:
    # Pepper's predefined postures (ALRobotPosture.getPostureList on Pepper).
    return ["Stand", "StandInit", "StandZero", "Crouch"]


class BridgeConfig(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    robot: str = "pepper"
    robot_url: str = "tcp://127.0.0.1:9559"
    robot_side: str = ""
    max_say: Annotated[int, msgspec.Meta(ge=1)] = 300
    speech_markup: bool = False
    postures: list[str] = msgspec.field(default_factory=_postures)
    animations: list[str] = msgspec.field(default_factory=_animations)
    rate_limit: Annotated[float, msgspec.Meta(gt=0)] = 5.0
    burst: Annotated[int, msgspec.Meta(ge=1)] = 10
    max_command_bytes: Annotated[int, msgspec.Meta(ge=256)] = 65536
    idle_posture: str = "Stand"
    service_wait: Annotated[float, msgspec.Meta(gt=0)] = 10.0
    robot_settings: dict[str, Any] = msgspec.field(default_factory=dict)
    zenoh: ZenohSpec = msgspec.field(default_factory=ZenohSpec)
    log: LogSpec = msgspec.field(default_factory=LogSpec)
    source: str = "<defaults>"

    def check(self) -> BridgeConfig:
        try:
            keys.check_robot_id(self.robot)
        except ValueError as exc:
            raise ConfigError(f"{self.source}: robot: {exc}") from None
        if "://" not in self.robot_url:
            raise ConfigError(f"{self.source}: robot_url: {self.robot_url!r} should look like tcp://HOST:9559")
        if self.robot_side:
            host, _, port = self.robot_side.rpartition(":")
            if not host or not port.isdigit():
                raise ConfigError(f"{self.source}: robot_side: {self.robot_side!r} should be HOST:PORT")
        if not self.idle_posture:
            raise ConfigError(f"{self.source}: idle_posture: empty; the safe idle needs a posture, e.g. Stand")
        return self


def _refuse_moved(raw: dict[str, Any], source: str) -> None:
    """One line for a setting the service now provides, rather than msgspec's "unknown field"."""
    settings = raw.get("robot_settings")
    moved = [name for name in raw if name in _MOVED]
    if isinstance(settings, dict) and "vocabulary" in settings:
        moved.append("robot_settings.vocabulary")
    if moved:
        name = moved[0]
        raise ConfigError(
            f"{source}: {name}: no longer a bridge setting (remove it): {_MOVED[name.rpartition('.')[2]]}"
        )


def load_bridge_config(path: str | os.PathLike[str] | None) -> BridgeConfig:
    if path is None:
        return BridgeConfig().check()
    text = read_file(path, "configuration", ConfigError)
    _refuse_moved(decode_toml(text, dict[str, Any], str(path), ConfigError), str(path))
    config = decode_toml(text, BridgeConfig, str(path), ConfigError)
    config.source = str(path)
    if config.zenoh.config and not Path(config.zenoh.config).is_absolute():
        config.zenoh.config = str(Path(path).parent / config.zenoh.config)  # read from the file's folder
    return config.check()
