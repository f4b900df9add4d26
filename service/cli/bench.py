"""The ``bench`` subcommand: the service against raw zenoh on this machine, printed.

Three kinds of process, as in production: the service (``serve``), a load
generator per step, and a raw zenoh echo (subscribe, publish back: the same
two hops with no work), all peers on loopback.

1. **Latency**: observation → command round trips, paced ``--pace`` apart,
   interleaved one for one with round trips through the echo and through a
   second service that decides on its event loop instead of in zenoh's
   callback thread, so all three see the same machine at the same moment.
   The ratio of the medians is the figure to compare.
2. **Stages**: what the service does per turn, timed in this process without
   a bus: the dispatch of one observation to its command (decode, turn
   alignment, belief update, policy, encodes), and a hand-off from another
   thread to the loop. The rest of the round trip is zenoh and the OS.
3. **Throughput**: for 1, 100 and 1,000 robots (of the 1,001 the service
   serves throughout, all listed in its configuration), rising rates of observations
   (each one a turn and a command: distance bands far/none alternating per
   robot). A rate passes when every observation got its command and the p99
   command lag is at most ``--max-lag``; the sweep of a robot count stops at
   the first rate that fails. Each line: the sustained rate, p50/p99 lag,
   observations that got no command (lost), commands the service made that
   never arrived (unseen: lost in zenoh, where nobody counts them), drops by
   cause (from the service's ``--metrics-listen``), the service's CPU (in
   cores) and RSS.

``--json`` prints the same figures as one JSON document.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from pepper_pomdp.cli.bench_load import (
    ECHO,
    LIGHT_ROBOTS,
    counters,
    free_port,
    light_load,
    peer,
    proc_stats,
    quantile,
    round_trips,
    stages,
    throughput,
)
from pepper_pomdp.cli.options import plain_text
from pepper_pomdp.errors import ConfigError

__all__ = ["add_commands"]

DEFAULT_ROBOTS = (1, 100, 1000)
DEFAULT_RATES = (1000, 2000, 5000, 10000, 20000, 50000)


def add_commands(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "bench",
        help="measure the service against raw zenoh on this machine (separate processes)",
        description=plain_text(__doc__.split("\n\n", 1)[1].split("``--json``")[0]) if __doc__ else None,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("--samples", type=int, default=500, help="round trips of each kind for the latency (default 500)")
    p.add_argument("--pace", type=float, default=0.001, help="seconds between round trips (default 0.001)")
    p.add_argument(
        "--robots",
        type=int,
        nargs="+",
        default=list(DEFAULT_ROBOTS),
        metavar="N",
        help="robot counts to sweep (default 1 100 1000)",
    )
    p.add_argument(
        "--rates",
        type=int,
        nargs="+",
        default=list(DEFAULT_RATES),
        metavar="OBS_PER_S",
        help="rates to try, rising (default 1000 2000 5000 10000 20000 50000)",
    )
    p.add_argument("--duration", type=float, default=3.0, help="seconds per rate (default 3)")
    p.add_argument("--max-lag", type=float, default=0.1, help="p99 command lag a rate may have, seconds (default 0.1)")
    p.add_argument("--skip-throughput", action="store_true", help="latency and stages only")
    p.add_argument("--skip-latency", action="store_true", help="throughput only (no latency, no stages)")
    p.add_argument(
        "--instances",
        type=int,
        default=1,
        metavar="N",
        help="run the throughput for 1, 2, ... N serve processes sharing the robots ([fleet] share = true), "
        "the load reaching them all (default 1: one service, not sharing)",
    )
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    p.add_argument(
        "--compare-with",
        metavar="DIR",
        help="also run the service found on PYTHONPATH=DIR (another version of pepper_pomdp) in the "
        "latency round trips, and both at light load over 250 robots, interleaved",
    )
    p.set_defaults(handler=bench_command)


# --- the command ---------------------------------------------------------------------------


def bench_command(args: argparse.Namespace) -> int:
    if args.instances < 1:
        raise ConfigError(f"--instances {args.instances}: at least 1")
    report: dict[str, Any] = {
        "machine": {"cpus": os.cpu_count(), "python": sys.version.split()[0], "load_average": os.getloadavg()}
    }
    with tempfile.TemporaryDirectory() as tmp:
        if not args.skip_latency or (args.instances == 1 and not args.skip_throughput):
            _one_service(args, Path(tmp), report)
        if args.instances > 1 and not args.skip_throughput:
            from pepper_pomdp.cli.bench_fleet import fleet_throughput

            report["fleet"] = {"instances": args.instances, "throughput": fleet_throughput(args, Path(tmp))}
    print(json.dumps(report, indent=2) if args.json else _text(report))
    return 0


def _one_service(args: argparse.Namespace, tmp: Path, report: dict[str, Any]) -> None:
    """The latency, stages and (one instance) throughput, into ``report``: the service, and unless
    ``--skip-latency`` the echo, the service deciding on its loop and the one compared with."""
    latency = not args.skip_latency
    echo_ep = f"tcp/127.0.0.1:{free_port()}"
    service_ep = f"tcp/127.0.0.1:{free_port()}"
    metrics = f"127.0.0.1:{free_port()}"
    loop_ep = f"tcp/127.0.0.1:{free_port()}"
    robots = (["lat"] if latency else []) + [f"b{i}" for i in range(max(args.robots, default=1))]
    config = tmp / "service.toml"
    config.write_text(
        f'robots = {json.dumps(robots)}\n[zenoh]\nlisten = ["{service_ep}"]\n[log]\nformat = "json"\nlevel = "warning"\n'
    )
    loop_config = tmp / "service-loop.toml"
    loop_config.write_text(f'robots = ["latloop"]\n[zenoh]\nlisten = ["{loop_ep}"]\n[log]\nlevel = "warning"\n')
    echo = on_loop = old = None
    if latency:
        echo = subprocess.Popen(
            [sys.executable, "-c", ECHO, echo_ep], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
        )
    service = subprocess.Popen(
        [sys.executable, "-m", "pepper_pomdp", "serve", "--config", str(config), "--metrics-listen", metrics],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env={**os.environ, "PEPPER_POMDP_DECIDE_ON_LOOP": "0"},
    )
    if latency:
        on_loop = subprocess.Popen(
            [sys.executable, "-m", "pepper_pomdp", "serve", "--config", str(loop_config)],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            env={**os.environ, "PEPPER_POMDP_DECIDE_ON_LOOP": "1"},
        )
    old_ep = f"tcp/127.0.0.1:{free_port()}"
    if latency and args.compare_with:
        old_config = tmp / "service-old.toml"
        old_robots = ["latold"] + [f"o{i}" for i in range(LIGHT_ROBOTS)]
        old_config.write_text(
            f'robots = {json.dumps(old_robots)}\n[zenoh]\nlisten = ["{old_ep}"]\n[log]\nlevel = "warning"\n'
        )
        old = subprocess.Popen(
            [sys.executable, "-m", "pepper_pomdp", "serve", "--config", str(old_config)],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            env={**os.environ, "PYTHONPATH": args.compare_with, "XDG_CACHE_HOME": str(tmp)},
        )
    try:
        if echo is not None:
            assert echo.stdout is not None
            if echo.stdout.readline().strip() != "ready":
                raise RuntimeError("the echo process did not start")
        metrics_url = f"http://{metrics}/metrics"
        deadline = time.monotonic() + 60
        while True:
            try:
                counters(metrics_url)
                break
            except OSError:
                if time.monotonic() > deadline or service.poll() is not None:
                    raise RuntimeError("the service did not start") from None
                time.sleep(0.1)
        if latency:
            if old is not None:
                time.sleep(3.0)  # it trains its policy at start
            with peer([echo_ep, service_ep, loop_ep] + ([old_ep] if old is not None else [])) as session:
                time.sleep(1.0)
                times = round_trips(session, args.samples, args.pace, old is not None)
            assert on_loop is not None
            on_loop.terminate()
            raw = statistics.median(times["raw"])
            report["latency"] = {
                "samples": args.samples,
                "pace_s": args.pace,
                **{
                    f"{k}_us": {"p50": statistics.median(v) * 1e6, "p99": quantile(v, 0.99) * 1e6}
                    for k, v in times.items()
                },
                "ratio_p50": statistics.median(times["callback"]) / raw,
                "ratio_p50_loop": statistics.median(times["loop"]) / raw,
                **({"ratio_p50_before": statistics.median(times["before"]) / raw} if old is not None else {}),
            }
            if old is not None:
                report["light_load"] = light_load(service_ep, service.pid, old_ep, old.pid)
            report["stages_us"] = stages(args.samples)
        if args.instances == 1 and not args.skip_throughput:
            report["throughput"] = throughput(args, service_ep, service.pid, metrics_url)
        report["service_rss_mb"] = proc_stats(service.pid)[1] / 2**20
    finally:
        for proc in (service, on_loop, old):
            if proc is not None:
                proc.terminate()
                proc.wait(timeout=10)
        if echo is not None:
            if echo.stdin is not None:
                echo.stdin.close()
            echo.terminate()
            echo.wait(timeout=10)


def _text(report: dict[str, Any]) -> str:
    m = report["machine"]
    lines = [
        f"pepper-pomdp bench: {m['cpus']} CPUs, Python {m['python']}, load average "
        + " ".join(f"{x:.1f}" for x in m["load_average"])
    ]
    if "latency" in report:
        lines += _latency_text(report)
    light = report.get("light_load")
    if light:
        lines.append(f"light load, {light['rate']} obs/s over {light['robots']} robots, runs in turn:")
        for name in ("after", "before"):
            runs = light[name]
            lines.append(
                f"  {name:<6} CPU "
                + ", ".join(f"{r['cpu_cores']:.2f}" for r in runs)
                + " cores   p50 lag "
                + ", ".join(f"{r['p50'] * 1000:.1f}" if r["p50"] is not None else "-" for r in runs)
                + " ms"
            )
    rows = report.get("throughput")
    if rows:
        lines.append("throughput (a rate passes with every command received and p99 lag within the limit):")
        lines.append(
            f"  {'robots':>6} {'rate/s':>7} {'sustained/s':>11} {'p50 ms':>7} {'p99 ms':>7} {'lost':>6} "
            f"{'unseen':>6} {'CPU':>5} {'RSS MB':>6}  drops"
        )
        for r in rows:
            lines.append(
                f"  {r['robots']:>6} {r['rate']:>7} {r['sustained']:>11.0f} {_ms(r['p50'])} {_ms(r['p99'])} "
                f"{r['lost']:>6} {r['unseen']:>6} {r['cpu_cores']:>5.2f} {r['rss_mb']:>6.0f}  {_drops(r)}"
            )
    if "service_rss_mb" in report:
        lines.append(f"service RSS at the end: {report['service_rss_mb']:.0f} MB")
    if "fleet" in report:
        lines += _fleet_text(report["fleet"])
    return "\n".join(lines)


def _latency_text(report: dict[str, Any]) -> list[str]:
    lat = report["latency"]
    lines = [
        f"latency, observation -> command, {lat['samples']} round trips of each kind interleaved, "
        f"{lat['pace_s'] * 1000:g} ms apart:"
    ]
    paths = [
        ("raw", "raw zenoh echo (two hops)", None),
        ("callback", "service, decides in callback", lat["ratio_p50"]),
        ("loop", "service, decides on its loop", lat["ratio_p50_loop"]),
    ]
    if "before_us" in lat:
        paths.append(("before", "service, --compare-with", lat["ratio_p50_before"]))
    for key, name, ratio in paths:
        t = lat[f"{key}_us"]
        lines.append(
            f"  {name:<30} p50 {t['p50']:7.0f} µs   p99 {t['p99']:7.0f} µs"
            + (f"   {ratio:.2f}x the raw median" if ratio is not None else "")
        )
    lines.append("stages, medians in this process:")
    for name, us in report["stages_us"].items():
        lines.append(f"  {us:7.0f} µs  {name}")
    return lines


def _fleet_text(fleet: dict[str, Any]) -> list[str]:
    lines = [
        f"throughput over 1 to {fleet['instances']} serve processes sharing the robots, the load reaching them all "
        "(CPU µs/obs: theirs summed, per observation sent; each: CPU cores, RSS MB, robots served):",
        f"  {'inst':>4} {'robots':>6} {'rate/s':>7} {'sustained/s':>11} {'p50 ms':>7} {'p99 ms':>7} {'lost':>6} "
        f"{'unseen':>6} {'dup':>5} {'µs/obs':>6}  each; drops",
    ]
    for r in fleet["throughput"]:
        us = f"{r['cpu_us_per_observation']:6.0f}" if r["cpu_us_per_observation"] is not None else "     -"
        each = "  ".join(f"{e['cpu_cores']:.2f} {e['rss_mb']:.0f} {e['robots_served']}" for e in r["each"])
        lines.append(
            f"  {r['instances']:>4} {r['robots']:>6} {r['rate']:>7} {r['sustained']:>11.0f} {_ms(r['p50'])} "
            f"{_ms(r['p99'])} {r['lost']:>6} {r['unseen']:>6} {r['duplicated']:>5} {us}  {each}; {_drops(r)}"
        )
    return lines


def _ms(seconds: float | None) -> str:
    return f"{seconds * 1000:7.1f}" if seconds is not None else "      -"


def _drops(row: dict[str, Any]) -> str:
    drops = ", ".join(f"{k} {v}" for k, v in row["drops"].items()) or "none"
    return drops + ("" if row["pass"] else "  <- fails")
