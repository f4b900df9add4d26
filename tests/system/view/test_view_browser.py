"""The live view as a person sees it: the paper's scenario, played for real, in headless Chromium.

The virtual Pepper, the bridge and `pepper-pomdp serve --view-listen` run as
their own processes; the page is loaded in Debian's Chromium (driven by
Playwright) and watched from inside with a MutationObserver, so the test
sees what appeared on the page and in which order, not just the end state.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

from tests.support.browser import chromium_page, chromium_path
from tests.support.paper import PAPER_ACTIONS
from tests.support.processes import Process, serve, service_config, virtual_pepper
from tests.support.zenoh_probe import Probe, free_port

pytestmark = pytest.mark.timeout(180)


# Records, as the page changes: every turn row added, every status trail shown,
# and the belief bars each time they change (with the turn they belong to).
RECORDER = """
window.recorded = {rows: [], statuses: [], bars: []};
document.addEventListener("DOMContentLoaded", () => {
  const log = window.recorded;
  new MutationObserver((mutations) => {
    for (const m of mutations) {
      for (const node of m.addedNodes) {
        if (node.nodeType === 1 && node.matches("#turns tbody tr")) {
          log.rows.push({turn: Number(node.dataset.turn), action: node.dataset.action});
        }
      }
      if (m.type === "attributes" && m.target.matches("#turns td.command")) {
        log.statuses.push({turn: Number(m.target.parentNode.dataset.turn), statuses: m.target.dataset.statuses});
      }
    }
    const bars = {};
    for (const block of document.querySelectorAll("#strata .stratum")) {
      bars[block.dataset.stratum] = Object.fromEntries(
        [...block.querySelectorAll(".bar-row")].map((r) => [r.dataset.state, Number(r.dataset.p)]));
    }
    const turn = document.querySelector("#turn-number").textContent;
    const last = log.bars[log.bars.length - 1];
    const entry = {turn, bars: JSON.stringify(bars)};
    if (turn && (!last || last.turn !== entry.turn || last.bars !== entry.bars)) log.bars.push(entry);
  }).observe(document.body, {childList: true, subtree: true, attributes: true, attributeFilter: ["data-statuses"]});
});
"""


@pytest.fixture
def loop(tmp_path: Path) -> Iterator[dict[str, Any]]:
    """The service with its view, a probe on the bus; the test starts the robot's side."""
    chromium_path()  # skip early, before starting processes, where there is no browser
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    started: list[Process] = []
    probe: Probe | None = None
    config = service_config(tmp_path / "service.toml")  # turn windows for the user the virtual Pepper plays
    try:
        service = serve(
            "--config", str(config), "--listen", endpoint, "--view-listen", "127.0.0.1:0", ready='"view ready"'
        )
        started.append(service)
        url = json.loads(next(line for line in service.lines if '"view ready"' in line))["url"]
        probe = Probe(endpoint)
        yield {"endpoint": endpoint, "url": url, "started": started, "probe": probe, "tmp": tmp_path}
    finally:
        for p in reversed(started):
            p.stop()
        if probe is not None:
            probe.close()


def test_the_page_shows_the_papers_scenario_turn_by_turn(loop: dict[str, Any]) -> None:
    tmp: Path = loop["tmp"]
    with chromium_page(tmp / "chromium-profile") as page:
        page.add_init_script(RECORDER)
        page.goto(loop["url"])
        page.wait_for_selector("#connection.conn-up")
        qi_port = free_port()
        pepper = virtual_pepper(qi_port)
        loop["started"].append(pepper)
        bridge = Process(
            [
                sys.executable,
                "-m",
                "pepper_pomdp.bridge_naoqi",
                "--robot",
                "r1",
                "--robot-url",
                f"tcp://127.0.0.1:{qi_port}",
                "--connect",
                loop["endpoint"],
            ],
            ready="bridge ready",
        )
        loop["started"].append(bridge)
        # The robot appears in the list, is selected, and its sixth turn ends with End carried out.
        page.wait_for_selector('#robots li[data-robot="r1"]', timeout=30_000)
        # Mid-dialogue, both strata are active: a picture of that too.
        page.wait_for_selector('#turns tbody tr[data-action="Cheer"]', timeout=60_000)
        page.wait_for_timeout(300)
        middle = tmp / "view-turn-4.png"
        page.screenshot(path=str(middle), full_page=True)
        print(f"\nscreenshot of the live view at turn 4: {middle}")  # noqa: T201 - for a person to look at
        page.wait_for_function(
            """() => { const row = document.querySelector('#turns tbody tr[data-action="End"] td.command');
                       return row && /\\b(done|failed)\\b/.test(row.dataset.statuses || ""); }""",
            timeout=90_000,
        )
        page.wait_for_timeout(300)  # the charts are drawn on the next frame
        shot = tmp / "view-papers-scenario.png"
        page.screenshot(path=str(shot), full_page=True)
        print(f"\nscreenshot of the live view: {shot}")  # noqa: T201 - for a person to look at
        recorded = page.evaluate("window.recorded")
        dom = page.evaluate(
            """() => ({
                rows: [...document.querySelectorAll('#turns tbody tr')].map((r) => ({
                    turn: Number(r.dataset.turn), action: r.dataset.action,
                    value: r.children[3].textContent, statuses: r.querySelector('td.command').dataset.statuses})),
                service: document.querySelector('#alive-service').dataset.alive,
                bridge: document.querySelector('#alive-bridge').dataset.alive,
                chip: document.querySelector('#robots li[data-robot="r1"]').dataset.status,
                runnerUp: document.querySelector('#decision .runner-up').textContent,
                evidence: Object.fromEntries([...document.querySelectorAll('#evidence .modality')].map(
                    (m) => [m.dataset.modality, m.querySelector('.hard') ? m.querySelector('.hard').textContent : 'soft'])),
                charts: document.querySelectorAll('#strata .chart canvas').length,
            })"""
        )
    probe: Probe = loop["probe"]
    snapshots = probe.of("r1", "belief")
    commands = probe.of("r1", "cmd")
    results = probe.of("r1", "result")
    assert [c["action"] for c in commands] == PAPER_ACTIONS

    # Turn rows appeared one by one, in turn order, with the paper's actions.
    acted = [r for r in recorded["rows"] if r["action"]]
    assert [r["action"] for r in acted] == PAPER_ACTIONS
    assert [r["turn"] for r in recorded["rows"]] == sorted(r["turn"] for r in recorded["rows"])
    # The table (newest first) shows what the bus carried: each turn's action and value.
    rows = list(reversed(dom["rows"]))
    assert [r["turn"] for r in rows] == [s["turn"] for s in snapshots]
    assert [r["action"] for r in rows] == [s.get("action", "") for s in snapshots]
    assert [r["value"] for r in rows if r["action"]] == [f"{s['value']:.3f}" for s in snapshots if s.get("action")]

    # Each command's statuses showed up as the bridge reported them: started, then its end.
    for command in commands:
        reported = [r["status"] for r in results if r["id"] == command["id"]]
        turn = command["turn"]
        shown = [s["statuses"] for s in recorded["statuses"] if s["turn"] == turn and s["statuses"]]
        assert shown, f"no status shown for turn {turn} ({command['action']})"
        assert shown[-1].split() == reported, (command["action"], shown, reported)
        # Statuses only grow: each shown trail extends the one before.
        for before, after in zip(shown, shown[1:], strict=False):
            assert after.startswith(before), shown
    assert [r["statuses"].split()[0] for r in rows if r["action"]] == ["started"] * 6

    # The belief bars moved turn by turn, and each turn's bars are that turn's snapshot.
    by_turn: dict[int, dict[str, dict[str, float]]] = {}
    for entry in recorded["bars"]:
        by_turn[int(entry["turn"].split()[-1])] = json.loads(entry["bars"])
    assert sorted(by_turn) == [s["turn"] for s in snapshots]
    order = [int(e["turn"].split()[-1]) for e in recorded["bars"]]
    assert order == sorted(order)
    for snapshot in snapshots:
        shown_bars = by_turn[snapshot["turn"]]
        assert set(shown_bars) == {s["name"] for s in snapshot["strata"]}
        for stratum in snapshot["strata"]:
            for state, p in stratum["belief"].items():
                assert shown_bars[stratum["name"]][state] == pytest.approx(p), (
                    snapshot["turn"],
                    stratum["name"],
                    state,
                )

    # The end of the story: End done, service and bridge up, evidence and runner-up shown, a chart per stratum.
    assert dom["service"] == "true" and dom["bridge"] == "true"
    assert dom["chip"] in ("ok", "acting")
    last = snapshots[-1]
    assert dom["evidence"]["distance"] == last["evidence"]["distance"]
    acting = next(s for s in last["strata"] if s["name"] == last["acting_stratum"])
    assert dom["runnerUp"].startswith(f"runner-up: {acting['runner_up']} ({acting['runner_up_value']:.3f})")
    assert dom["charts"] == len(last["strata"])


def test_a_fleet_shows_as_coloured_tiles_that_filter_and_open(tmp_path: Path) -> None:
    chromium_path()
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    probe = Probe.listening(endpoint)
    port = free_port()
    view = Process(
        [sys.executable, "-m", "pepper_pomdp", "view", "--view-listen", f"127.0.0.1:{port}", "--connect", endpoint],
        ready="view on",
        stream="stdout",
    )
    try:
        robots = [f"r{i:02d}" for i in range(20)]
        tokens = {r: probe.session.liveliness().declare_token(f"pepper/{r}/alive/service") for r in robots}
        with chromium_page(tmp_path / "chromium-profile") as page:
            page.goto(f"http://127.0.0.1:{port}/#r00")
            page.wait_for_selector("#connection.conn-up")
            page.wait_for_function("document.querySelectorAll('#robots li').length === 20", timeout=15_000)
            for n, robot in enumerate(robots):
                body = {
                    "robot": robot,
                    "turn": n + 1,
                    "action": "Call",
                    "acting_stratum": "distance",
                    "value": 44.9,
                    "command_id": f"c-{robot}",
                    "strata": [{"name": "distance", "belief": {"None": 0.2, "Far": 0.7, "Near": 0.1}}],
                }
                probe.session.put(
                    f"pepper/{robot}/cmd/action",
                    json.dumps(
                        {"id": f"c-{robot}", "robot": robot, "turn": n + 1, "stratum": "distance", "action": "Call"}
                    ),
                )
                probe.session.put(f"pepper/{robot}/state/belief", json.dumps(body))
                status = "failed" if robot == "r07" else "done"
                probe.session.put(
                    f"pepper/{robot}/evt/action",
                    json.dumps({"id": f"c-{robot}", "status": status, "reason": "arm blocked"}),
                )
            tokens["r13"].undeclare()  # its service is gone
            expected = {r: "trouble" if r == "r07" else "down" if r == "r13" else "ok" for r in robots}
            # zenoh keeps order per key only: each robot's result may come after another's token
            shown = "Object.fromEntries([...document.querySelectorAll('#robots li')].map(li => [li.dataset.robot, li.dataset.status]))"
            try:
                page.wait_for_function(
                    f"(expected) => {{ const shown = {shown}; return Object.keys(expected).length === Object.keys(shown).length && Object.entries(expected).every(([r, s]) => shown[r] === s); }}",
                    arg=expected,
                    timeout=15_000,
                )
            finally:
                assert page.evaluate(shown) == expected
            assert page.evaluate("document.querySelector('#robots').classList.contains('dense')")
            assert "18 ok" in page.inner_text("#fleet-counts") and "1 trouble" in page.inner_text("#fleet-counts")
            page.select_option("#status-filter", "trouble")
            visible = page.evaluate(
                "[...document.querySelectorAll('#robots li')].filter(li => !li.hidden).map(li => li.dataset.robot)"
            )
            assert visible == ["r07"]
            page.click('#robots li[data-robot="r07"]')
            page.wait_for_function("document.querySelector('#robot-name').textContent === 'r07'")
            page.wait_for_selector('#turns tbody tr[data-turn="8"] td.command[data-statuses="failed"]')
            assert page.get_attribute("#decision .statuses .status", "title") == "arm blocked"
            page.select_option("#status-filter", "")
            page.wait_for_timeout(300)
            shot = tmp_path / "view-fleet.png"
            page.screenshot(path=str(shot), full_page=True)
            print(f"\nscreenshot of the fleet view: {shot}")  # noqa: T201 - for a person to look at
    finally:
        view.stop()
        probe.close()


def test_each_tile_and_the_detail_show_the_service_that_serves_the_robot(tmp_path: Path) -> None:
    """Two services sharing the robots (their tokens on the bus): each tile shows its owner's short id,
    the one rendezvous hashing gives it; the fleet part counts the robots per service; when one
    service goes, its robots show the other."""
    from pepper_pomdp.schemas import keys
    from pepper_pomdp.schemas.ownership import owner

    chromium_path()
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    probe = Probe.listening(endpoint)
    port = free_port()
    view = Process(
        [sys.executable, "-m", "pepper_pomdp", "view", "--view-listen", f"127.0.0.1:{port}", "--connect", endpoint],
        ready="view on",
        stream="stdout",
    )
    a, b = "a1b2c3d4e5f60718293a4b5c6d7e8f90", "0f1e2d3c4b5a69788796a5b4c3d2e1f0"
    try:
        liveliness = probe.session.liveliness()
        robots = [f"r{i:02d}" for i in range(20)]
        tokens = [liveliness.declare_token(keys.alive(r, "service")) for r in robots]
        shared = {x: liveliness.declare_token(keys.service_member(x)) for x in (a, b)}
        expected = {r: str(owner(r, [a, b])) for r in robots}
        counts = {x: str(sum(o == x for o in expected.values())) for x in (a, b)}
        owners = "Object.fromEntries([...document.querySelectorAll('#robots li')].map(li => [li.dataset.robot, li.dataset.owner]))"
        services = "Object.fromEntries([...document.querySelectorAll('#services li')].map(li => [li.dataset.service, li.dataset.robots]))"
        same = "(want, shown) => Object.keys(want).length === Object.keys(shown).length && Object.entries(want).every(([k, v]) => shown[k] === v)"
        with chromium_page(tmp_path / "chromium-profile") as page:
            page.goto(f"http://127.0.0.1:{port}/#r03")
            page.wait_for_selector("#connection.conn-up")
            try:
                page.wait_for_function(f"(want) => ({same})(want, {owners})", arg=expected, timeout=15_000)
                page.wait_for_function(f"(want) => ({same})(want, {services})", arg=counts, timeout=15_000)
            finally:
                assert page.evaluate(owners) == expected
            tiles = page.evaluate(
                "Object.fromEntries([...document.querySelectorAll('#robots li')].map(li => [li.dataset.robot, li.querySelector('.owner').textContent]))"
            )
            assert tiles == {r: o[:8] for r, o in expected.items()}  # the short form, on the tile itself
            assert page.get_attribute('#robots li[data-robot="r03"]', "title").endswith(f"served by {expected['r03']}")
            assert page.inner_text("#services").split() == [
                word
                for x in sorted((a, b), key=lambda x: (-int(counts[x]), x))
                for word in (x[:8], counts[x], "robots")
            ]
            page.wait_for_function(f"document.querySelector('#owner').dataset.owner === '{expected['r03']}'")
            assert page.inner_text("#owner") == f"served by {expected['r03'][:8]}"
            assert "sharing the robots" in (page.get_attribute("#owner", "title") or "")

            shared[b].undeclare()  # b stops: a serves every robot
            page.wait_for_function(f"(want) => ({same})(want, {owners})", arg=dict.fromkeys(robots, a), timeout=15_000)
            page.wait_for_function(f"(want) => ({same})(want, {services})", arg={a: "20"}, timeout=15_000)
            page.wait_for_function(f"document.querySelector('#owner').dataset.owner === '{a}'")
            shot = tmp_path / "view-owners.png"
            page.screenshot(path=str(shot), full_page=True)
            print(f"\nscreenshot of the owners in the view: {shot}")  # noqa: T201 - for a person to look at
        for token in [*tokens, shared[a]]:
            token.undeclare()
    finally:
        view.stop()
        probe.close()
