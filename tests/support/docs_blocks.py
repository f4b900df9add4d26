"""The command blocks of the documentation, and what their ``docs-test`` markers say.

A block is a fenced block marked ``sh``, ``bash`` or ``console``. What a test
does with it is said, when it is not "run it", by one HTML comment on the
line before its fence (a blank line between is allowed)::

    <!-- docs-test: skip reason="needs a robot" -->
    <!-- docs-test: by=tests/system/service/test_demo.py -->
    <!-- docs-test: background, ready="service ready" -->
    <!-- docs-test: background, after=previous, ready="watching", expect="-> Greet" -->
    <!-- docs-test: after=previous -->

- ``skip reason="..."``: not run, and the test says why (the reason is required);
- ``by=PATH``: run by that test file, which must exist and either read this
  page (it names it) or hold each of the block's command lines, as written or
  as the strings of an argument list;
- ``background``: each of its commands is started in the background, in
  order (as from terminals of their own), and the block is ready when their
  output holds ``ready="..."``; they are stopped (SIGTERM) when the blocks
  that follow with ``after=previous`` are done;
- ``expect="..."`` (on a background block): what its output holds by the time
  the blocks after it are done, e.g. the decision a watcher shows;
- ``after=previous``: run in the same shell session as the block before it on
  the page, while that one's background commands run.

Options are separated by commas; values with spaces are quoted.
"""

from __future__ import annotations

import re
import shlex
from dataclasses import dataclass, field
from pathlib import Path

from tests.support.paths import REPO

#: The pages whose blocks are run; deploy/README.md stays beside the files it installs.
PAGES = (
    "README.md",
    *sorted(p.relative_to(REPO).as_posix() for p in (REPO / "docs").glob("*.md")),
    "deploy/README.md",
)
#: Pages whose every block is run by a test of their own, which reads the page.
PAGE_TESTS = {"docs/ros2.md": "tests/system/docs/test_ros2_docs.py"}
LANGUAGES = ("sh", "bash", "console")
OPTIONS = {"skip", "reason", "by", "background", "ready", "expect", "after"}

_FENCE = re.compile(
    r"^(?P<indent> *)```(?P<lang>[\w-]*)[^\n]*\n(?P<body>.*?)^(?P=indent)```[ \t]*$",
    re.MULTILINE | re.DOTALL,
)
_MARKER = re.compile(r"<!--\s*docs-test:(?P<options>(?:(?!-->).)*)-->[ \t]*\n(?:[ \t]*\n)?[ \t]*\Z", re.DOTALL)


class MarkerError(ValueError):
    """Raised when a docs-test marker names an option this runner does not know, or lacks a value."""


@dataclass(frozen=True)
class Block:
    """One command block: where it is, its language, its text, and its marker's options."""

    page: str
    line: int
    lang: str
    text: str
    options: dict[str, str] = field(default_factory=dict)

    @property
    def name(self) -> str:
        return f"{self.page}:{self.line}"

    def commands(self) -> list[str]:
        """The command lines: ``$ `` lines of a console block; of a shell block, every line but comments,
        continuations joined."""
        if self.lang == "console":
            lines = [line[2:] for line in self.text.splitlines() if line.startswith("$ ")]
        else:
            lines = self.text.replace("\\\n", " ").splitlines()
        return [line.strip() for line in lines if line.strip() and not line.lstrip().startswith("#")]

    def script(self) -> str:
        """What bash runs: the block as written (a console block's ``$ `` lines); in a background block each
        command is started in the background, in order, as from terminals of its own."""
        if "background" in self.options:
            started = [re.sub(r"^(.*?)(\s{2,}#.*)?$", r"\1 &\2", line) for line in self.commands()]
            return "\n".join([*started, "wait"]) + "\n"
        if self.lang == "console":
            return "\n".join(self.commands()) + "\n"
        return self.text


def parse_marker(text: str) -> dict[str, str]:
    """``skip reason="x", by=PATH`` -> ``{"skip": "", "reason": "x", "by": "PATH"}``."""
    lexer = shlex.shlex(text, posix=True)
    lexer.whitespace += ","
    lexer.whitespace_split = True
    options: dict[str, str] = {}
    for word in lexer:
        key, _, value = word.partition("=")
        if key not in OPTIONS:
            raise MarkerError(f"unknown docs-test option {key!r} in {text.strip()!r}")
        options[key] = value
    if "skip" in options and not options.get("reason"):
        raise MarkerError(f"a skipped block says why (reason=...): {text.strip()!r}")
    if "background" in options and not options.get("ready"):
        raise MarkerError(f"a background block says what it prints when ready (ready=...): {text.strip()!r}")
    if "expect" in options and ("background" not in options or not options["expect"]):
        raise MarkerError(f"expect=... is for what a background block prints: {text.strip()!r}")
    if "after" in options and options["after"] != "previous":
        raise MarkerError(f"after= takes 'previous' only: {text.strip()!r}")
    if "by" in options and not options["by"]:
        raise MarkerError(f"by= names a test file: {text.strip()!r}")
    return options


def page_blocks(page: str) -> list[Block]:
    """Every sh, bash and console block of ``page`` (a path relative to the checkout), in order."""
    text = (REPO / page).read_text(encoding="utf-8")
    found = []
    for match in _FENCE.finditer(text):
        if match["lang"] not in LANGUAGES:
            continue
        before = text[: match.start()]
        start = before.rfind("<!--")
        marker = _MARKER.match(before, start) if start >= 0 else None
        options = parse_marker(marker["options"]) if marker else {}
        body = "\n".join(line[len(match["indent"]) :] for line in match["body"].splitlines()) + "\n"
        found.append(Block(page, before.count("\n") + 1, match["lang"], body, options))
    return found


def all_blocks() -> list[Block]:
    return [block for page in PAGES for block in page_blocks(page)]


def groups(blocks: list[Block]) -> list[list[Block]]:
    """Blocks run together: one, and the blocks after it on its page that say ``after=previous``."""
    out: list[list[Block]] = []
    for block in blocks:
        if "after" in block.options:
            if not out or out[-1][-1].page != block.page:
                raise MarkerError(f"{block.name}: after=previous, but no block comes before it on the page")
            out[-1].append(block)
        else:
            out.append([block])
    return out


def deferred_to(block: Block) -> str | None:
    """The test file that runs ``block``, when another test does."""
    return block.options.get("by") or PAGE_TESTS.get(block.page)


def _as_arguments(line: str, source: str) -> bool:
    """Whether every argument of ``line`` after its program is a string of ``source``, as in an argv list."""
    words = shlex.split(line, comments=True)[1:]
    return bool(words) and all(f'"{word}"' in source or f"'{word}'" in source for word in words)


def check_deferral(block: Block, test_file: str) -> None:
    """That ``test_file`` exists and runs ``block``: it reads the page, or holds each command line (as written,
    or as the strings of an argument list)."""
    path = REPO / test_file
    assert path.is_file(), f"{block.name}: the test named to run it, {test_file}, does not exist"
    source = path.read_text(encoding="utf-8")
    page = Path(block.page)
    names_page = (
        block.page in source
        or f'"{page.parent}" / "{page.name}"' in source
        or (page.parent == Path(".") and f'"{page.name}"' in source)
    )
    if names_page:
        return
    bare = [re.sub(r"(?<![\w/])\.venv/bin/", "", line) for line in block.commands()]
    missing = [line for line in bare if line not in source and not _as_arguments(line, source)]
    assert not missing, f"{block.name}: {test_file} neither reads {block.page} nor holds these lines: {missing}"
