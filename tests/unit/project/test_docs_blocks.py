"""The docs runner's reading of pages: blocks, markers, groups, and what a deferral must show."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.support import docs_blocks
from tests.support.docs_blocks import Block, MarkerError, check_deferral, groups, parse_marker

PAGE = """# A page

<!-- docs-test: background, ready="service ready" -->
```sh
.venv/bin/pepper-pomdp serve             # terminal 1
.venv/bin/pepper-pomdp watch
```

<!-- docs-test: after=previous -->

```bash
.venv/bin/pepper-pomdp inject r1 distance '{"band": "far"}'
```

```text
not a command
```

<!-- docs-test: skip reason="needs a robot, on the network" -->
```console
$ pepper-bridge --robot pepper
output line
```
"""


@pytest.fixture
def page(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> str:
    (tmp_path / "page.md").write_text(PAGE, encoding="utf-8")
    monkeypatch.setattr(docs_blocks, "REPO", tmp_path)
    return "page.md"


def test_blocks_markers_and_groups(page: str) -> None:
    found = docs_blocks.page_blocks(page)
    assert [b.lang for b in found] == ["sh", "bash", "console"]
    serve, inject, bridge = found
    assert serve.options == {"background": "", "ready": "service ready"}
    assert inject.options == {"after": "previous"}
    assert bridge.options == {"skip": "", "reason": "needs a robot, on the network"}
    assert bridge.commands() == ["pepper-bridge --robot pepper"]
    assert serve.script() == (
        ".venv/bin/pepper-pomdp serve &             # terminal 1\n.venv/bin/pepper-pomdp watch &\nwait\n"
    )
    assert [[b.line for b in g] for g in groups(found)] == [
        [serve.line, inject.line],
        [bridge.line],
    ]


@pytest.mark.parametrize(
    "marker",
    ["skip", 'skip reason=""', "background", 'expect="x"', "after=next", "by=", "timeout=3"],
)
def test_a_marker_that_cannot_be_followed_is_refused(marker: str) -> None:
    with pytest.raises(MarkerError):
        parse_marker(marker)


def test_a_first_block_cannot_come_after_a_previous_one() -> None:
    with pytest.raises(MarkerError, match="no block comes before"):
        groups([Block("a.md", 3, "sh", "true\n", {"after": "previous"})])


def test_a_deferral_names_a_test_that_reads_the_page_or_holds_the_lines(page: str, tmp_path: Path) -> None:
    block = Block(page, 5, "sh", ".venv/bin/pepper-pomdp simulate distance=far\n", {"by": "t.py"})
    with pytest.raises(AssertionError, match="does not exist"):
        check_deferral(block, "t.py")
    (tmp_path / "t.py").write_text("nothing to do with it\n")
    with pytest.raises(AssertionError, match="neither reads"):
        check_deferral(block, "t.py")
    (tmp_path / "t.py").write_text('run(["pepper-pomdp", "simulate", "distance=far"])\n')
    check_deferral(block, "t.py")
    (tmp_path / "t.py").write_text('PAGE = REPO / "page.md"\n')
    check_deferral(block, "t.py")
