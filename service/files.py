"""Reading the project's files: regular files of a sane size only, and TOML into msgspec Structs.

Every error names the file and says what was wrong, in one line: a path that
is a directory, a FIFO (which would block the reader for ever) or a device
(``/dev/zero`` never ends), a file larger than the cap, TOML nested deeper
than the reader can follow.
"""

from __future__ import annotations

import os
import stat
from typing import TypeVar

import msgspec

from pepper_pomdp.errors import PepperPomdpError

__all__ = ["MAX_FILE_BYTES_ENV", "Table", "decode_toml", "max_file_bytes", "read_file"]

T = TypeVar("T")

#: The cap on a file read whole: far above any configuration, model or policy
#: the project uses (the largest standard model here is under 1 MB), far below
#: what would exhaust a robot PC's memory. The environment variable lifts it.
DEFAULT_MAX_FILE_BYTES = 64 * 1024 * 1024
MAX_FILE_BYTES_ENV = "PEPPER_POMDP_MAX_FILE_BYTES"


class Table(msgspec.Struct, forbid_unknown_fields=True, kw_only=True):
    """A table of a configuration file. Strict: a misspelt key is reported, never silently ignored."""


def max_file_bytes() -> int:
    """The cap on a file's size: ``$PEPPER_POMDP_MAX_FILE_BYTES`` if set, else 64 MiB."""
    text = os.environ.get(MAX_FILE_BYTES_ENV, "").strip()
    if not text:
        return DEFAULT_MAX_FILE_BYTES
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value <= 0:
        raise PepperPomdpError(f"{MAX_FILE_BYTES_ENV}={text!r}: expected a positive number of bytes")
    return value


def _kind(mode: int) -> str:
    if stat.S_ISDIR(mode):
        return "a directory"
    if stat.S_ISFIFO(mode):
        return "a FIFO (named pipe)"
    if stat.S_ISSOCK(mode):
        return "a socket"
    if stat.S_ISCHR(mode) or stat.S_ISBLK(mode):
        return "a device"
    return "not a regular file"


def _size(n: int) -> str:
    return f"{n / 2**20:.1f} MiB" if n >= 2**20 else f"{n} bytes"


def read_file(
    path: str | os.PathLike[str], what: str, error: type[PepperPomdpError], *, limit: int | None = None
) -> bytes:
    """The bytes of the regular file ``path``; ``error`` naming the file and ``what`` it should have been.

    Refused: anything but a regular file (checked on the open descriptor, which
    is opened non-blocking so that a FIFO cannot hang the reader), and files
    over ``limit`` bytes (default ``max_file_bytes()``).
    """
    cap = max_file_bytes() if limit is None else limit
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0))
    except IsADirectoryError:
        raise error(f"{path}: cannot read the {what}: it is a directory") from None
    except OSError as exc:
        raise error(f"{path}: cannot read the {what}: {exc.strerror}") from None
    try:
        info = os.fstat(fd)
        if not stat.S_ISREG(info.st_mode):
            raise error(f"{path}: cannot read the {what}: it is {_kind(info.st_mode)}, not a file")
        if info.st_size > cap:
            raise error(
                f"{path}: the {what} is {_size(info.st_size)}, more than the {_size(cap)} allowed "
                f"(set {MAX_FILE_BYTES_ENV} to read larger files)"
            )
        chunks: list[bytes] = []
        got = 0
        while got <= cap:  # up to one byte over the cap: a file that grew since fstat
            chunk = os.read(fd, min(1 << 20, cap + 1 - got))
            if not chunk:
                break
            chunks.append(chunk)
            got += len(chunk)
        data = b"".join(chunks)
    except OSError as exc:
        raise error(f"{path}: cannot read the {what}: {exc.strerror}") from None
    finally:
        os.close(fd)
    if len(data) > cap:
        raise error(
            f"{path}: the {what} is more than the {_size(cap)} allowed (set {MAX_FILE_BYTES_ENV} to read larger files)"
        )
    return data


def decode_toml(text: str | bytes, kind: type[T], source: str, error: type[PepperPomdpError]) -> T:
    """Decode and validate TOML as ``kind``; ``error`` says where, as msgspec does."""
    try:
        return msgspec.toml.decode(text, type=kind)
    except msgspec.ValidationError as exc:
        raise error(f"{source}: {exc}") from None
    except msgspec.DecodeError as exc:
        raise error(f"{source}: not valid TOML: {exc}") from None
    except RecursionError:
        # The TOML reader and the validation recurse once per level of arrays
        # or inline tables within each other; no file of the project nests
        # more than a few levels.
        raise error(f"{source}: not a usable file: arrays or inline tables nested too deeply") from None
