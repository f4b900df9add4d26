"""The documentation's shape: a short README, and relative links that lead somewhere."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

from tests.support.docs_blocks import PAGES
from tests.support.paths import REPO

_FENCED = re.compile(r"^ *```.*?^ *```", re.MULTILINE | re.DOTALL)
_LINK = re.compile(r"(?<!!)\[[^\]]*\]\(([^)\s]+)\)")


def _headings(path: Path) -> set[str]:
    """GitHub's anchors for a page's headings: lower case, punctuation out, spaces as hyphens."""
    text = _FENCED.sub("", path.read_text(encoding="utf-8"))
    anchors = set()
    for title in re.findall(r"^#{1,6} +(.+?) *$", text, re.MULTILINE):
        plain = re.sub(r"[`*_]|\[([^\]]*)\]\([^)]*\)", r"\1", title).lower()
        anchors.add(re.sub(r"[^\w\- ]", "", plain).replace(" ", "-"))
    return anchors


def _links(page: str) -> list[str]:
    text = _FENCED.sub("", (REPO / page).read_text(encoding="utf-8"))
    text = re.sub(r"`[^`\n]*`", "", text)  # code spans are not links
    return [t for t in _LINK.findall(text) if not re.match(r"[a-z][a-z0-9+.-]*:", t)]


def test_the_readme_is_at_most_200_lines() -> None:
    lines = (REPO / "README.md").read_text(encoding="utf-8").count("\n")
    assert lines <= 200, f"README.md has {lines} lines; what is more than the quick start belongs in docs/"


@pytest.mark.parametrize("page", PAGES)
def test_every_relative_link_leads_to_a_file_and_heading_that_exist(page: str) -> None:
    broken = []
    for target in _links(page):
        path, _, anchor = target.partition("#")
        file = (REPO / page).parent / path if path else REPO / page
        if not file.exists():
            broken.append(f"{target}: no {file.relative_to(REPO) if file.is_relative_to(REPO) else file}")
        elif anchor and file.suffix == ".md" and anchor not in _headings(file):
            broken.append(f"{target}: no heading #{anchor} in {file.relative_to(REPO)}")
    assert not broken, f"{page}: " + "; ".join(broken)


def test_each_page_of_docs_is_linked_from_the_readme() -> None:
    readme = set(_links("README.md"))
    pages = {p.relative_to(REPO).as_posix() for p in (REPO / "docs").glob("*.md")}
    assert not {p for p in pages if p not in readme}, "pages of docs/ the README does not point to"
