"""Recordings ROS 2 can read: a rosbag2 folder (``metadata.yaml`` and one MCAP file).

Written with rosbags' rosbag2 writer and its MCAP storage: one MCAP channel per
ROS 2 topic, its schema the type's ``ros2msg`` definition with the types it
nests, its messages CDR, as ``ros2 bag record -s mcap`` writes them; rosbag2,
rosbags and Foxglove read it as ROS 2 data. Each message is logged at the
time the adapter sent or received it.

The folder is complete once the writer is closed (``metadata.yaml`` is
written then); a process killed before leaves an MCAP file without its
summary, which ``ros2 bag reindex`` repairs.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from pepper_pomdp.errors import PepperPomdpError
from pepper_pomdp.ros2 import types

__all__ = ["BagError", "BagWriter"]


class BagError(PepperPomdpError):
    """Raised when a ROS 2 recording cannot be written."""


class BagWriter:
    """Writes CDR messages on ROS 2 topics into a new rosbag2 folder (MCAP storage)."""

    def __init__(self, path: str | os.PathLike[str]) -> None:
        types.typestore()  # says what to install when rosbags is missing
        from rosbags.rosbag2 import StoragePlugin, Writer

        self.path = Path(path)
        if self.path.exists():
            raise BagError(f"{self.path}: already exists; a ROS 2 recording goes into a new folder")
        try:
            self._writer: Any = Writer(self.path, version=9, storage_plugin=StoragePlugin.MCAP)
            self._writer.open()
        except Exception as exc:  # rosbags' WriterError, or the OS's
            raise BagError(f"{self.path}: cannot start the ROS 2 recording: {exc}") from None
        self._connections: dict[tuple[str, str], Any] = {}
        self.messages = 0

    def write(self, topic: str, type_name: str, cdr: bytes, time_ns: int) -> None:
        connection = self._connections.get((topic, type_name))
        if connection is None:
            connection = self._connections[(topic, type_name)] = self._writer.add_connection(
                topic, type_name, msgdef=types.msgdef(type_name), rihs01=types.type_hash(type_name)
            )
        self._writer.write(connection, time_ns, cdr)
        self.messages += 1

    def close(self) -> None:
        self._writer.close()

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
