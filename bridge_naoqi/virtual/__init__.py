"""A virtual Pepper: NAOqi 2.5 services on a real ``qi`` session, a journal and a scripted user.

Clients connect to it exactly as to a robot (``qi.Session().connect(url)``,
``session.service("ALMemory")``...). Python 3 only; ``qi`` is imported by
the modules that need it (``naoqi``, ``pepper``), not by this file or
``scenario``, so scenarios can be checked without libqi.

- ``VirtualPepper`` (``pepper``): start/stop or ``with``, ``.url``,
  ``.journal`` / ``.calls()``, ``.play(scenario)``, ``.raise_event()``;
- ``VirtualPepperControl`` (``control``): the same from another process;
- ``UserAction`` / ``ScenarioRun`` (``user``): what the scripted user did, and a scenario playing;
- ``load_scenario`` / ``parse_scenario`` (``scenario``): the scripted user's TOML;
- ``main`` (``cli``): ``python -m pepper_pomdp.bridge_naoqi.virtual --listen tcp://127.0.0.1:9559``.
"""

from __future__ import annotations

from typing import Any

__all__ = [
    "Call",
    "Journal",
    "Scenario",
    "ScenarioError",
    "Step",
    "Timing",
    "VirtualPepper",
    "VirtualPepperError",
    "load_scenario",
    "main",
    "parse_scenario",
]

_WHERE = {
    "Call": "journal",
    "Journal": "journal",
    "Scenario": "scenario",
    "ScenarioError": "scenario",
    "Step": "scenario",
    "load_scenario": "scenario",
    "parse_scenario": "scenario",
    "Timing": "naoqi",
    "VirtualPepper": "pepper",
    "VirtualPepperError": "pepper",
    "main": "cli",
}


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        from importlib import import_module

        return getattr(import_module(f"{__name__}.{_WHERE[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
