"""The text of ``pepper-pomdp init``'s single files: service.toml, bridge.toml and robot.json.

Each is commented for a person to edit, and loads as written; the zenoh
table says how the program reaches the others (one machine, or a router).
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterable

from pepper_pomdp.errors import ConfigError

__all__ = [
    "DEFAULT_PORT",
    "bracketed",
    "bridge_toml",
    "check_robot",
    "host_port",
    "robot_json",
    "service_toml",
    "zenoh_table_for",
]

DEFAULT_PORT = 7447
ROBOT_ID = re.compile(r"^[A-Za-z0-9_-]+$")


def check_robot(robot: str) -> None:
    """Refuse a robot id that cannot be a key chunk or a file name."""
    if not ROBOT_ID.match(robot):
        raise ConfigError(f"robot id {robot!r}: letters, digits, - and _ only")


def host_port(text: str) -> tuple[str, int]:
    """``HOST[:PORT]`` (an IPv6 address in brackets) as a host and a port, 7447 by default."""
    host, sep, port = text.rpartition(":")
    if sep and port.isdigit() and host and not host.endswith(":"):
        return host.strip("[]"), int(port)
    return text.strip("[]"), DEFAULT_PORT


def bracketed(host: str) -> str:
    """The host as it goes before ``:PORT`` in a zenoh endpoint (an IPv6 address in brackets)."""
    return f"[{host}]" if ":" in host else host


def zenoh_table_for(router: str | None, role: str) -> str:
    """The ``[zenoh]`` table of the service's or a bridge's file: one machine, or a client of ``router``."""
    if router is None:
        if role == "service":
            return (
                "[zenoh]\n"
                "# One machine: a zenoh peer listening on tcp/127.0.0.1:7447 only (the embedded default);\n"
                "# the bridge and the other programs connect there. To go through a router instead:\n"
                '#   mode = "client"\n#   connect = ["tcp/ROUTER:7447"]\n#   listen = []\n'
                "# or name a zenoh JSON5 file (deploy/zenoh/*.json5, pepper-pomdp init secured):\n"
                '#   config = "service-zenoh.json5"   # read beside this file\n'
                'config = ""\n'
            )
        return (
            "[zenoh]\n"
            "# One machine: a zenoh peer that connects to the service on tcp/127.0.0.1:7447 (the\n"
            "# embedded default) and listens on a loopback port of its own. Through a router:\n"
            '#   mode = "client"\n#   connect = ["tcp/ROUTER:7447"]\n#   listen = []\n'
            "# or name a zenoh JSON5 file (read beside this file when relative):\n"
            '#   config = "bridge-r1-zenoh.json5"\n'
            'config = ""\n'
        )
    host, port = host_port(router)
    return (
        "[zenoh]\n"
        "# A zenoh client of the router: it listens on nothing and opens one connection there.\n"
        "# If the router cannot be reached at start, the program exits (systemd starts it again);\n"
        "# once connected, a lost router is reconnected to in the background.\n"
        'mode = "client"\n'
        f'connect = ["tcp/{bracketed(host)}:{port}"]\n'
        "listen = []\n"
    )


def service_toml(zenoh_table: str, *, robots: Iterable[str] = ("*",)) -> str:
    listed = ", ".join(json.dumps(r) for r in robots)
    return f"""\
# The dialogue service's settings: pepper-pomdp serve --config THIS-FILE
# (written by pepper-pomdp init). Every key is optional; the full list is in
# service/config.py and service/dialogue/settings.py of the source.

# Which robots this service serves: ["*"] for any id, or a list, e.g. ["r1", "r2"].
robots = [{listed}]

# The POMDP model: "paper" (built in) or a .toml / .pomdp / .pomdpx file.
model = "paper"
# A policy trained for it (pepper-pomdp train -o policy.json); without one the
# service trains Q-learning at start and caches the result.
# policy = "policy.json"

# What the robots hear and do: the bridges get it from this file (and only from
# here). A table changes only what it names.
# [observations.speech]
# vocabulary = {{ "howdy" = "greet" }}   # added to the default phrases
# [actions.Greet]
# say = "Hi there."                    # keeps Greet's animation

{zenoh_table}
[log]
# auto: readable lines on a terminal, JSON lines otherwise (journald, containers).
format = "auto"
level = "info"
"""


def bridge_toml(robot: str, robot_url: str, zenoh_table: str, *, robot_side: str = "") -> str:
    side = (
        f'robot_side = "{robot_side}"\n'
        if robot_side
        else '# robot_side = "127.0.0.1:9600"   # talk to the robot side on the robot\'s Python 2.7 instead\n'
    )
    return f"""\
# The NAOqi bridge's settings: pepper-bridge --config THIS-FILE
# (written by pepper-pomdp init). Every key is optional; the full list is in
# bridge_naoqi/config.py of the source. --robot and --robot-url override the two below.

# The robot's id on the bus (pepper/{robot}/...), and NAOqi's address
# (NAOqi 2.5: tcp://HOST:9559; 2.9: tcps://HOST:9503).
robot = "{robot}"
robot_url = "{robot_url}"
{side}
# What a command from the bus may make the robot do, whoever sent it:
# commands per second (and how many at once), characters to say, postures.
rate_limit = 5.0
burst = 10
max_say = 300
speech_markup = false
postures = ["Stand", "StandInit", "StandZero", "Crouch"]
# Animation paths allowed (default: every stock animation for a standing Pepper).
# animations = ["animations/Stand/Gestures/*"]
# Where the robot goes when the service is lost.
idle_posture = "Stand"
# Warn after this many seconds without a service for this robot id.
service_wait = 10.0

# The robot side's settings (python -m bridge_naoqi.robot --help lists them).
[robot_settings]
# hear_feedback = "off"

{zenoh_table}
[log]
format = "auto"
level = "info"
"""


def robot_json(url: str) -> str:
    settings = {
        "url": url,
        "connect_timeout_s": 3.0,
        "reconnect_max_s": 5.0,
        "watchdog_period_s": 0.5,
        "watchdog_timeout_s": 1.0,
        "people_timeout_s": 3.0,
        "sonar": False,
        "touch": True,
        "speech_min_confidence": 0.4,
        "hear_feedback": "eyes",
        "asr_language": None,
    }
    return json.dumps(settings, indent=2) + "\n"
