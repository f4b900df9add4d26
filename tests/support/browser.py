"""Headless Chromium for the view's tests: Debian's `chromium`, driven by Playwright.

Playwright's own browser builds cannot be downloaded here, so it drives the
system's binary (``executable_path``); tests skip, saying why, where either is missing.
"""

from __future__ import annotations

import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import pytest

#: What Chromium needs as root in a container, and no calls home.
CHROMIUM_FLAGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
    "--disable-dev-shm-usage",
]


def chromium_path() -> str:
    path = shutil.which("chromium") or shutil.which("chromium-browser")
    if path is None:
        pytest.skip("no chromium on this machine (Debian: apt-get install chromium; .ci/run does it)")
    return path


@contextmanager
def chromium_page(profile: Path, width: int = 1400, height: int = 1100) -> Iterator[Any]:
    """A page of a fresh headless Chromium (its profile in ``profile``)."""
    executable = chromium_path()
    playwright_api = pytest.importorskip("playwright.sync_api", reason="needs playwright (the test extra)")
    with playwright_api.sync_playwright() as p:
        context = p.chromium.launch_persistent_context(
            str(profile),
            executable_path=executable,
            headless=True,
            args=CHROMIUM_FLAGS,
            viewport={"width": width, "height": height},
        )
        try:
            yield context.pages[0] if context.pages else context.new_page()
        finally:
            context.close()
