"""When a recorder starts a new MCAP file and how often it flushes: shared by ``record`` and ``serve --record``."""

from __future__ import annotations

import os
from dataclasses import dataclass

from pepper_pomdp.runtime.recording import RecordingWriter

__all__ = ["DEFAULT_MAX_DURATION", "DEFAULT_MAX_SIZE", "FileRotation"]

MEGABYTE = 1024 * 1024
DEFAULT_MAX_SIZE = 256  # MB per file
DEFAULT_MAX_DURATION = 3600.0  # seconds per file


@dataclass(frozen=True, kw_only=True)
class FileRotation:
    """A new file past ``max_size`` megabytes or ``max_duration`` seconds; on disk at least every ``flush`` seconds."""

    max_size: float = DEFAULT_MAX_SIZE
    max_duration: float = DEFAULT_MAX_DURATION
    flush: float = 1.0  # the most a crash can lose

    def writer(self, directory: str | os.PathLike[str], *, prefix: str = "pepper") -> RecordingWriter:
        return RecordingWriter(
            directory,
            prefix=prefix,
            max_bytes=int(self.max_size * MEGABYTE),
            max_seconds=self.max_duration,
            flush_every=self.flush,
        )
