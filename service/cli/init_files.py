"""Where ``pepper-pomdp init`` writes: existing files kept, secrets private, each read back by its loader."""

from __future__ import annotations

import json
import os
from pathlib import Path

from pepper_pomdp.errors import ConfigError

__all__ = ["check_free", "check_loads", "write_file"]


def check_free(paths: list[Path], force: bool) -> None:
    """Refuse to overwrite an existing file unless ``force``."""
    if force:
        return
    taken = [str(p) for p in paths if p.exists()]
    if taken:
        raise ConfigError(f"{taken[0]} exists: keeping it (--force overwrites)")


def write_file(path: Path, text: str, *, private: bool = False) -> None:
    """Write ``text``; ``private``: for its owner only (mode 0600), as passwords and keys are."""
    try:
        if path.parent != Path():
            path.parent.mkdir(parents=True, exist_ok=True)
        if private:
            fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
            os.fchmod(fd, 0o600)
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                f.write(text)
        else:
            path.write_text(text, encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{path}: cannot write it: {exc.strerror}") from None


def check_loads(path: Path) -> None:
    """Read back what was written, with the loader that will read it."""
    if path.suffix == ".toml" and path.name.startswith("service"):
        from pepper_pomdp.config import load_config

        load_config(path)
    elif path.suffix == ".toml":
        from pepper_pomdp.files import decode_toml

        decode_toml(path.read_bytes(), dict, str(path), ConfigError)
    elif path.suffix == ".json5":
        import zenoh

        from pepper_pomdp.runtime.zenoh_config import zenoh_reason

        try:
            zenoh.Config.from_file(str(path))
        except Exception as exc:  # zenoh's ZError
            raise ConfigError(f"{path}: written, but zenoh cannot read it: {zenoh_reason(exc)}") from None
    elif path.suffix == ".json":
        json.loads(path.read_text(encoding="utf-8"))
