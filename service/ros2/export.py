"""The service's own recordings (JSON on its keys) as ROS 2 recordings, offline.

Each robot's commands, results and belief snapshots in a recording made by
``pepper-pomdp record`` or ``serve --record`` become the messages the adapter
would have published for them, on the same topics (under ``/<robot id>``, '-' made '_', when
the files hold several robots), logged at their bus time. Observations stay
out: they were the robot's own sensors, not ROS 2 topics.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import msgspec

from pepper_pomdp.ros2 import rmw, types
from pepper_pomdp.ros2.bag import BagWriter
from pepper_pomdp.ros2.mapping import OUTPUT_TYPES, SOURCES, Ros2Config, to_ros
from pepper_pomdp.runtime.recording import ReadLimits, read_recording
from pepper_pomdp.schemas import decoder_for, keys

__all__ = ["ExportCounts", "export_recordings"]


class ExportCounts(msgspec.Struct):
    """What an export wrote and left out."""

    messages: int = 0
    skipped: int = 0  # observations, liveliness, health: no output of the adapter's
    invalid: int = 0  # a payload that is not its key's message
    robots: list[str] = msgspec.field(default_factory=list)


def export_recordings(
    files: Iterable[Path], bag: BagWriter, config: Ros2Config, limits: ReadLimits | None = None
) -> ExportCounts:
    counts = ExportCounts()
    outputs = {name: topic for name, topic in msgspec.structs.asdict(config.outputs).items() if topic}

    def outputs_of(key: str) -> list[str]:
        try:
            parsed = keys.parse(key)
        except ValueError:
            return []
        channel = parsed.channel
        return [n for n in outputs if SOURCES[n][0] == channel and (channel != "state" or parsed.name == "belief")]

    entries = [entry for path in files for entry in read_recording(path, limits).entries]
    robots = sorted({keys.robot_of(entry.key) for entry in entries if outputs_of(entry.key)})
    counts.robots = robots
    for entry in entries:
        names = outputs_of(entry.key)
        if not names:
            counts.skipped += 1
            continue
        try:
            message = decoder_for(SOURCES[names[0]][1]).decode(entry.payload)
        except (msgspec.DecodeError, ValueError):
            counts.invalid += 1
            continue
        namespace = config.namespace or (rmw.namespace_for(keys.robot_of(entry.key)) if len(robots) > 1 else "")
        for name in names:
            topic = rmw.qualify(outputs[name], namespace)
            cdr = types.encode(to_ros(name, message, entry.log_time), OUTPUT_TYPES[name])
            bag.write(topic, OUTPUT_TYPES[name], cdr, int(entry.log_time * 1e9))
            counts.messages += 1
    return counts
