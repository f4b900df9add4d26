"""``pepper-pomdp bench --instances N``: the throughput of 1 to N ``serve`` processes sharing the robots.

Each step starts its instances afresh, with one configuration (the robots
listed, ``[fleet] share = true``), each listening on an endpoint of its own,
connecting to those started before it, with its own ``--metrics-listen``. It
waits until the robots' split is settled: every instance's metrics list the
robots it serves, and those sets are disjoint and cover every robot (an
instance that missed another's sharing token would serve robots of the
other's too), in two refreshes running, and each robot's
``pepper/{robot}/alive/service`` is held once. The load then connects to every
instance and its observations reach them all; each instance refuses those
of the robots it does not serve (``not_served``, among the drops).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from pepper_pomdp.cli.bench_load import (
    METRICS_REFRESH,
    drops_during,
    free_port,
    load,
    metrics_up,
    passed,
    peer,
    proc_stats,
    scrape,
    settled,
    step_outcome,
)

__all__ = ["Instances", "fleet_throughput"]

#: Seconds the instances have to start and settle the robots' split.
SETTLE_TIMEOUT = 90.0
#: Seconds of lead per robot, beyond one instance's, for the warm-up to be answered.
WARM_UP_PER_ROBOT = 0.005


class Instances:
    """``count`` sharing ``serve`` processes over ``robots`` (ids), started and stopped together."""

    def __init__(self, count: int, robots: Sequence[str], folder: Path) -> None:
        self.robots = list(robots)
        self.folder = folder
        self.config = folder / "service-shared.toml"
        self.config.write_text(
            f'robots = {json.dumps(self.robots)}\n[fleet]\nshare = true\n[log]\nformat = "json"\nlevel = "warning"\n'
        )
        self.endpoints = [f"tcp/127.0.0.1:{free_port()}" for _ in range(count)]
        self.metrics = [f"http://127.0.0.1:{free_port()}/metrics" for _ in range(count)]
        self.procs: list[subprocess.Popen[bytes]] = []

    def __enter__(self) -> Instances:
        try:
            for i, endpoint in enumerate(self.endpoints):
                connect = [arg for before in self.endpoints[:i] for arg in ("--connect", before)]
                listen = self.metrics[i].removeprefix("http://").removesuffix("/metrics")
                with (self.folder / f"instance-{i + 1}.log").open("wb") as log:
                    proc = subprocess.Popen(
                        [sys.executable, "-m", "pepper_pomdp", "serve", "--config", str(self.config)]
                        + ["--listen", endpoint, *connect, "--metrics-listen", listen],
                        stdout=subprocess.DEVNULL,
                        stderr=log,
                        env={**os.environ, "PEPPER_POMDP_DECIDE_ON_LOOP": "0"},
                    )
                self.procs.append(proc)
                self._wait_for_metrics(i)  # each one up before the next connects to it
            self.wait_settled()
        except BaseException:
            self.stop()
            raise
        return self

    def __exit__(self, *_exc: object) -> None:
        self.stop()

    @property
    def pids(self) -> list[int]:
        return [p.pid for p in self.procs]

    def stop(self) -> None:
        for proc in self.procs:
            proc.terminate()
        for proc in self.procs:
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=10)

    def _wait_for_metrics(self, i: int) -> None:
        if not metrics_up(self.metrics[i], self.procs[i]):
            said = (self.folder / f"instance-{i + 1}.log").read_text(errors="replace").strip()[-500:]
            raise RuntimeError(f"sharing instance {i + 1} did not start: {said or 'nothing said'}")

    def served(self) -> list[frozenset[str]]:
        """The robots each instance serves, from its metrics."""
        return [scrape(url)[2] for url in self.metrics]

    def wait_settled(self) -> list[frozenset[str]]:
        """The robots each instance serves, once the split is whole and the same in two refreshes running."""
        deadline = time.monotonic() + SETTLE_TIMEOUT
        last: list[frozenset[str]] | None = None
        everyone = set(self.robots)
        while True:
            served = self.served()
            whole = sum(len(s) for s in served) == len(everyone) and set().union(*served) == everyone
            if whole and served == last and self._tokens_held_once():
                return served
            if time.monotonic() > deadline:
                counts = ", ".join(str(len(s)) for s in served)
                raise RuntimeError(
                    f"the {len(self.procs)} sharing instances did not settle the split of {len(everyone)} robots "
                    f"within {SETTLE_TIMEOUT:.0f} s (they serve {counts})"
                )
            last = served if whole else None
            time.sleep(METRICS_REFRESH + 0.1)

    def _tokens_held_once(self) -> bool:
        """Whether each robot's ``alive/service`` token is held, by one instance only."""
        import zenoh

        from pepper_pomdp.schemas import keys

        with peer(self.endpoints) as session:
            time.sleep(0.3)
            # A channel with room for every reply: a full one stalls the query (zenoh's default holds 256).
            room = 2 * len(self.robots) + 64
            replies = [
                list(session.liveliness().get(key, handler=zenoh.handlers.FifoChannel(room), timeout=5.0))
                for key in (keys.service_member("*"), keys.alive("*", "service"))
            ]
        shared = [r for r in replies[0] if r.ok is not None]
        held = [str(r.ok.key_expr) for r in replies[1] if r.ok is not None]
        ours = {keys.alive(r, "service") for r in self.robots}
        mine = [k for k in held if k in ours]
        return len(shared) == len(self.procs) and len(mine) == len(set(mine)) == len(ours)


def fleet_throughput(args: argparse.Namespace, folder: Path) -> list[dict[str, Any]]:
    """The throughput sweep for 1, 2, ... ``args.instances`` sharing instances; a row per step."""
    rows: list[dict[str, Any]] = []
    names = [f"b{i}" for i in range(max(args.robots, default=1))]
    for count in range(1, args.instances + 1):
        with Instances(count, names, folder) as fleet:
            for robots in args.robots:
                for rate in sorted(args.rates):
                    row = _step(args, fleet, count, robots, rate)
                    rows.append(row)
                    if not row["pass"]:
                        break
    return rows


def _step(args: argparse.Namespace, fleet: Instances, count: int, robots: int, rate: int) -> dict[str, Any]:
    before = [scrape(url, robots) for url in fleet.metrics]
    # The warm-up (an observation per robot at once) answered before the start, or its commands
    # would be taken for the load's: several instances take longer over many robots.
    lead = 2.5 + (WARM_UP_PER_ROBOT * robots if count > 1 else 0.0)
    result = load(fleet.endpoints, robots, rate, args.duration, service_pids=fleet.pids, lead=lead)
    rss = [proc_stats(pid)[1] for pid in fleet.pids]
    after = settled(lambda: [scrape(url, robots) for url in fleet.metrics])
    drops: dict[str, int] = {}
    made = []
    for (drops0, made0, _), (drops1, made1, _) in zip(before, after, strict=True):
        for cause, n in drops_during(drops0, drops1).items():
            drops[cause] = drops.get(cause, 0) + n
        made.append(int(made1 - made0))
    load_robots = {f"b{i}" for i in range(robots)}
    outcome = step_outcome(result, sum(made))
    return {
        "instances": count,
        "robots": robots,
        "rate": rate,
        **outcome,
        "duplicated": result["duplicated"],
        "drops": drops,
        "cpu_us_per_observation": sum(result["cpu_seconds"]) / result["sent"] * 1e6 if result["sent"] else None,
        "each": [
            {
                "robots_served": len(served & load_robots),
                "commands": n,
                "cpu_cores": cpu / args.duration,
                "rss_mb": r / 2**20,
            }
            for (_, _, served), n, cpu, r in zip(after, made, result["cpu_seconds"], rss, strict=True)
        ],
        "pass": passed(outcome, args.max_lag),
    }
