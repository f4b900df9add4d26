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
import threading
import time
import urllib.request
from pathlib import Path
from typing import Any

from pepper_pomdp.cli.options import plain_text

__all__ = ["add_commands"]

DEFAULT_ROBOTS = (1, 100, 1000)
DEFAULT_RATES = (1000, 2000, 5000, 10000, 20000, 50000)
#: Seconds between two refreshes of the service's metrics (its housekeeping period).
METRICS_REFRESH = 1.0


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
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    p.add_argument(
        "--compare-with",
        metavar="DIR",
        help="also run the service found on PYTHONPATH=DIR (another version of pepper_pomdp) in the "
        "latency round trips, and both at light load over 250 robots, interleaved",
    )
    p.set_defaults(handler=bench_command)


# --- helper processes ------------------------------------------------------------------

ECHO = """
import sys, zenoh
c = zenoh.Config()
for k, v in {"mode": '"peer"', "scouting/multicast/enabled": "false", "listen/endpoints": '["%s"]' % sys.argv[1]}.items():
    c.insert_json5(k, v)
with zenoh.open(c) as s:
    pub = s.declare_publisher("bench/echo/out")
    sub = s.declare_subscriber("bench/echo/in", lambda sample: pub.put(sample.payload))
    print("ready", flush=True)
    sys.stdin.read()
"""

# The load runs as two processes, so that neither the sending nor the receiving
# waits for the other's GIL: a sender that puts observation i (robot i mod N) at
# start + i/rate, and a receiver that takes the commands from a zenoh channel,
# each robot's k-th command answering its k-th observation after the start. A
# command's lag is its arrival less the time its observation was due: a sender
# falling behind its schedule counts as lag too.
# Both halves: their arguments and a peer session connected to the service only.
LOAD_COMMON = """
import json, sys, threading, time
import zenoh
endpoint, robots, rate, duration, prefix, start = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), \\
    float(sys.argv[4]), sys.argv[5], float(sys.argv[6])
c = zenoh.Config()
for k, v in {"mode": '"peer"', "scouting/multicast/enabled": "false", "scouting/gossip/enabled": "false",
             "connect/endpoints": '["%s"]' % endpoint}.items():
    c.insert_json5(k, v)
"""

LOAD_SENDER = (
    LOAD_COMMON
    + """
with zenoh.open(c) as s:
    pubs = [s.declare_publisher("pepper/%s%d/obs/distance" % (prefix, i), congestion_control=zenoh.CongestionControl.BLOCK)
            for i in range(robots)]
    bands = [b'{"band": "far"}', b'{"band": "none"}']
    for p in pubs:  # every robot exists and has left: the next "far" is a turn
        p.put(bands[1])
    time.sleep(max(0.0, start - time.time()))
    total, i = int(rate * duration), 0
    while i < total:
        due = min(total, int((time.time() - start) * rate) + 1)
        while i < due:
            pubs[i % robots].put(bands[(i // robots) % 2])
            i += 1
        time.sleep(0.0005)
    print(json.dumps({"sent": total, "send_seconds": time.time() - start}), flush=True)
    time.sleep(0.5)
"""
)

LOAD_RECEIVER = (
    LOAD_COMMON
    + """total = int(rate * duration)
counts = [0] * robots
lags = []
early = [0]  # answers to the warm-up, counted for the commands the service made
def receive(handler):
    try:
        while True:
            sample = handler.recv()
            now = time.time()
            key = str(sample.key_expr)
            name = key[7:key.index("/", 7)]
            if not name.startswith(prefix) or not name[len(prefix):].isdigit():
                continue  # another robot's
            if now < start:
                early[0] += 1  # an answer to the warm-up
                continue
            r = int(name[len(prefix):])
            i = counts[r] * robots + r
            counts[r] += 1
            lags.append(now - (start + i / rate))
    except zenoh.ZError:
        return  # undeclared: the run is over
with zenoh.open(c) as s:
    # as each robot's bridge has its own key: declared, so that zenoh keeps their routes (Bus.expect)
    declared = [s.declare_keyexpr("pepper/%s%d/cmd/action" % (prefix, i)) for i in range(robots)]
    sub = s.declare_subscriber("pepper/*/cmd/action", zenoh.handlers.FifoChannel(1 << 20))
    thread = threading.Thread(target=receive, args=(sub.handler,), daemon=True)
    thread.start()
    print("ready", flush=True)
    end = start + duration
    time.sleep(max(0.0, end - time.time()))
    last, quiet = (len(lags), time.time()), end + 10.0  # the last commands: all, or none for 2 s (within 10 s)
    while len(lags) < total and time.time() < quiet:
        time.sleep(0.05)
        if len(lags) != last[0]:
            last = (len(lags), time.time())
        elif time.time() > last[1] + 2.0:
            break
    sub.undeclare()
    thread.join(5)
    ordered = sorted(lags)
    q = lambda x: ordered[min(len(ordered) - 1, int(x * len(ordered)))] if ordered else None
    print(json.dumps({"received": len(ordered), "early": early[0], "p50": q(0.5), "p99": q(0.99),
                      "max": ordered[-1] if ordered else None}), flush=True)
"""
)


def _load(
    endpoint: str, robots: int, rate: float, duration: float, prefix: str = "b", service_pid: int | None = None
) -> dict[str, Any]:
    """Offer ``rate`` observations/s over ``robots`` robots for ``duration`` s; what came back.

    With ``service_pid``, also the service's CPU (in cores) while the load was offered.
    """
    start = time.time() + 2.5  # both processes connected and warmed up by then
    args = [endpoint, str(robots), str(rate), str(duration), prefix, repr(start)]
    receiver = subprocess.Popen(
        [sys.executable, "-c", LOAD_RECEIVER, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    assert receiver.stdout is not None
    if receiver.stdout.readline().strip() != "ready":
        receiver.kill()
        raise RuntimeError(f"the load's receiver did not start: {receiver.communicate()[1].strip()[-500:]}")
    sender = subprocess.Popen(
        [sys.executable, "-c", LOAD_SENDER, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    cpu = None
    if service_pid is not None:
        time.sleep(max(0.0, start - time.time()))
        cpu0 = _proc_stats(service_pid)[0]
        time.sleep(max(0.0, start + duration - time.time()))
        cpu = (_proc_stats(service_pid)[0] - cpu0) / duration
    sent_out, sent_err = sender.communicate(timeout=duration + 120)
    out, err = receiver.communicate(timeout=duration + 120)
    if sender.returncode != 0 or receiver.returncode != 0:
        raise RuntimeError(f"the load generator failed: {(sent_err + err).strip()[-500:]}")
    return {
        **json.loads(sent_out.strip().splitlines()[-1]),
        **json.loads(out.strip().splitlines()[-1]),
        "cpu_cores": cpu,
    }


def _peer(connect: list[str]) -> Any:
    import zenoh

    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("scouting/gossip/enabled", "false")  # each process meets only those it names
    config.insert_json5("connect/endpoints", json.dumps(connect))
    return zenoh.open(config)


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def _proc_stats(pid: int) -> tuple[float, int]:
    """(CPU seconds used so far, RSS bytes) of a process, from /proc."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    cpu = (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    rss = int(fields[21]) * os.sysconf("SC_PAGE_SIZE")
    return cpu, rss


def _settled(url: str, robots: int) -> tuple[dict[str, float], float]:
    """``_counters`` once the service's metrics have caught up: the same in two refreshes running."""
    last = None
    for _ in range(5):
        time.sleep(METRICS_REFRESH + 0.1)
        now = _counters(url, robots)
        if now == last:
            break
        last = now
    return now


def _counters(url: str, robots: int = 0, prefix: str = "b") -> tuple[dict[str, float], float]:
    """From the service's metrics: drops and refusals summed over robots, by cause; the commands
    made for the load's robots (``{prefix}0`` to ``{prefix}{robots - 1}``)."""
    drops: dict[str, float] = {}
    commands = 0.0
    load = {f'robot="{prefix}{i}"' for i in range(robots)}
    with urllib.request.urlopen(url, timeout=5) as response:
        for line in response.read().decode().splitlines():
            if line.startswith(("pepper_pomdp_dropped_total{", "pepper_pomdp_refused_total{")):
                labels, value = line.rsplit(" ", 1)
                cause = labels.split('cause="' if "dropped" in labels else 'reason="', 1)[1].split('"', 1)[0]
                drops[cause] = drops.get(cause, 0.0) + float(value)
            elif line.startswith("pepper_pomdp_commands_total{"):
                labels, value = line.rsplit(" ", 1)
                if labels[len("pepper_pomdp_commands_total{") : -1] in load:
                    commands += float(value)
    return drops, commands


# --- the measurements ----------------------------------------------------------------------


def _round_trips(session: Any, samples: int, pace: float, compare: bool) -> dict[str, list[float]]:
    """Interleaved, ``samples`` times: a raw echo round trip, an observation → command through
    the service deciding in zenoh's callback thread, and one through a service deciding on its loop."""
    arrived = threading.Event()
    robots = {"callback": "lat", "loop": "latloop", **({"before": "latold"} if compare else {})}
    subs = [session.declare_subscriber("bench/echo/out", lambda _s: arrived.set())]
    subs += [session.declare_subscriber(f"pepper/{r}/cmd/action", lambda _s: arrived.set()) for r in robots.values()]
    raw_pub = session.declare_publisher("bench/echo/in")
    pubs = {k: session.declare_publisher(f"pepper/{r}/obs/distance") for k, r in robots.items()}
    times: dict[str, list[float]] = {"raw": [], **{k: [] for k in robots}}
    bands = [b'{"band": "far"}', b'{"band": "none"}']
    for pub in pubs.values():
        pub.put(bands[1])
    time.sleep(1.0)
    try:
        for i in range(samples):
            paths = [(raw_pub, bands[0], times["raw"])] + [(pub, bands[i % 2], times[k]) for k, pub in pubs.items()]
            for pub, payload, into in paths:
                arrived.clear()
                t0 = time.perf_counter()
                pub.put(payload)
                if not arrived.wait(5.0):
                    raise RuntimeError("no answer within 5 s")
                into.append(time.perf_counter() - t0)
                time.sleep(pace)
    finally:
        for s in subs:
            s.undeclare()
    return times


def _stages(samples: int) -> dict[str, float]:
    """Medians (µs) of what the service does per turn, in this process, without a bus."""
    import asyncio

    import zenoh

    from pepper_pomdp.app import DialogueService, load_brain
    from pepper_pomdp.config import ServiceConfig
    from pepper_pomdp.runtime.bus import Handoff, Inbound
    from pepper_pomdp.schemas import keys

    config = ServiceConfig()
    service = DialogueService(config, zenoh.Config(), *load_brain(config))
    bands = [b'{"band": "far"}', b'{"band": "none"}']
    dispatch: list[float] = []
    for i in range(samples + 50):
        item = Inbound("obs", keys.observation("s1", "distance"), bands[i % 2], None, time.time(), size=10)
        t0 = time.perf_counter()
        out = service.handle([item], time.monotonic())
        dispatch.append(time.perf_counter() - t0)
        assert any(p.key.endswith("/cmd/action") for p in out) or i == 0
    handoff_times: list[float] = []

    async def hop() -> None:
        loop = asyncio.get_running_loop()
        handoff: Handoff[float] = Handoff(16)
        handoff.bind(loop)
        got = asyncio.Event()

        def take(items: list[float]) -> None:
            handoff_times.append(time.perf_counter() - items[0])
            got.set()

        handoff.deliver_to(take)
        for _ in range(samples):
            got.clear()
            threading.Thread(target=lambda: handoff.push(time.perf_counter())).start()
            await got.wait()
            await asyncio.sleep(0.001)

    asyncio.run(hop())
    return {
        "observation to command, in process (dispatch, decode, turn, belief update, policy, encodes)": statistics.median(
            dispatch[50:]
        )
        * 1e6,
        "hand-off from a zenoh thread to the loop (call_soon_threadsafe per batch)": statistics.median(handoff_times)
        * 1e6,
    }


LIGHT_ROBOTS = 250  # the older service refused more than 256 robots


def _light_load(new_ep: str, new_pid: int, old_ep: str, old_pid: int, rounds: int = 2) -> dict[str, Any]:
    """Both services at 100 obs/s over 250 robots, in turn: the CPU an idle fleet costs."""
    out: dict[str, Any] = {"robots": LIGHT_ROBOTS, "rate": 100, "after": [], "before": []}
    for _ in range(rounds):
        for name, endpoint, pid, prefix in (("after", new_ep, new_pid, "b"), ("before", old_ep, old_pid, "o")):
            result = _load(endpoint, LIGHT_ROBOTS, 100, 3, prefix, service_pid=pid)
            out[name].append(
                {
                    "cpu_cores": result["cpu_cores"],
                    "p50": result["p50"],
                    "p99": result["p99"],
                    "lost": result["sent"] - result["received"],
                }
            )
    return out


def _throughput(args: argparse.Namespace, endpoint: str, service_pid: int, metrics_url: str) -> list[dict[str, Any]]:
    rows: list[dict[str, Any]] = []
    time.sleep(1.5)  # the latency's round trips counted in the metrics first (they refresh each second)
    for robots in args.robots:
        for rate in sorted(args.rates):
            before_drops, before_made = _counters(metrics_url, robots)
            result = _load(endpoint, robots, rate, args.duration, service_pid=service_pid)
            rss = _proc_stats(service_pid)[1]
            after_drops, after_made = _settled(metrics_url, robots)
            drops = {
                k: int(v - before_drops.get(k, 0.0)) for k, v in after_drops.items() if v - before_drops.get(k, 0.0)
            }
            lost = result["sent"] - result["received"]
            # Commands the service made that never reached the load: lost in zenoh, counted by nobody.
            unseen = int(after_made - before_made) - result["received"] - result["early"]
            ok = lost == 0 and result["p99"] is not None and result["p99"] <= args.max_lag
            rows.append(
                {
                    "robots": robots,
                    "rate": rate,
                    "sent": result["sent"],
                    "received": result["received"],
                    "sustained": result["received"] / result["send_seconds"],
                    "p50": result["p50"],
                    "p99": result["p99"],
                    "lost": lost,
                    "unseen": unseen,
                    "drops": drops,
                    "cpu_cores": result["cpu_cores"],
                    "rss_mb": rss / 2**20,
                    "pass": ok,
                }
            )
            if not ok:
                break
    return rows


# --- the command ---------------------------------------------------------------------------


def bench_command(args: argparse.Namespace) -> int:
    echo_ep = f"tcp/127.0.0.1:{_free_port()}"
    service_ep = f"tcp/127.0.0.1:{_free_port()}"
    metrics = f"127.0.0.1:{_free_port()}"
    report: dict[str, Any] = {
        "machine": {"cpus": os.cpu_count(), "python": sys.version.split()[0], "load_average": os.getloadavg()}
    }
    loop_ep = f"tcp/127.0.0.1:{_free_port()}"
    robots = ["lat"] + [f"b{i}" for i in range(max(args.robots, default=1))]
    with tempfile.TemporaryDirectory() as tmp:
        config = Path(tmp) / "service.toml"
        config.write_text(
            f'robots = {json.dumps(robots)}\n[zenoh]\nlisten = ["{service_ep}"]\n'
            '[log]\nformat = "json"\nlevel = "warning"\n'
        )
        loop_config = Path(tmp) / "service-loop.toml"
        loop_config.write_text(f'robots = ["latloop"]\n[zenoh]\nlisten = ["{loop_ep}"]\n[log]\nlevel = "warning"\n')
        echo = subprocess.Popen(
            [sys.executable, "-c", ECHO, echo_ep], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True
        )
        service = subprocess.Popen(
            [sys.executable, "-m", "pepper_pomdp", "serve", "--config", str(config), "--metrics-listen", metrics],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            env={**os.environ, "PEPPER_POMDP_DECIDE_ON_LOOP": "0"},
        )
        on_loop = subprocess.Popen(
            [sys.executable, "-m", "pepper_pomdp", "serve", "--config", str(loop_config)],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            env={**os.environ, "PEPPER_POMDP_DECIDE_ON_LOOP": "1"},
        )
        old = None
        old_ep = f"tcp/127.0.0.1:{_free_port()}"
        if args.compare_with:
            old_config = Path(tmp) / "service-old.toml"
            old_robots = ["latold"] + [f"o{i}" for i in range(LIGHT_ROBOTS)]
            old_config.write_text(
                f'robots = {json.dumps(old_robots)}\n[zenoh]\nlisten = ["{old_ep}"]\n[log]\nlevel = "warning"\n'
            )
            old = subprocess.Popen(
                [sys.executable, "-m", "pepper_pomdp", "serve", "--config", str(old_config)],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
                env={**os.environ, "PYTHONPATH": args.compare_with, "XDG_CACHE_HOME": tmp},
            )
        try:
            assert echo.stdout is not None
            if echo.stdout.readline().strip() != "ready":
                raise RuntimeError("the echo process did not start")
            metrics_url = f"http://{metrics}/metrics"
            deadline = time.monotonic() + 60
            while True:
                try:
                    _counters(metrics_url)
                    break
                except OSError:
                    if time.monotonic() > deadline or service.poll() is not None:
                        raise RuntimeError("the service did not start") from None
                    time.sleep(0.1)
            if old is not None:
                time.sleep(3.0)  # it trains its policy at start
            with _peer([echo_ep, service_ep, loop_ep] + ([old_ep] if old is not None else [])) as session:
                time.sleep(1.0)
                times = _round_trips(session, args.samples, args.pace, old is not None)
            on_loop.terminate()
            raw = statistics.median(times["raw"])
            report["latency"] = {
                "samples": args.samples,
                "pace_s": args.pace,
                **{f"{k}_us": {"p50": statistics.median(v) * 1e6, "p99": _q(v, 0.99) * 1e6} for k, v in times.items()},
                "ratio_p50": statistics.median(times["callback"]) / raw,
                "ratio_p50_loop": statistics.median(times["loop"]) / raw,
                **({"ratio_p50_before": statistics.median(times["before"]) / raw} if old is not None else {}),
            }
            if old is not None:
                report["light_load"] = _light_load(service_ep, service.pid, old_ep, old.pid)
            report["stages_us"] = _stages(args.samples)
            if not args.skip_throughput:
                report["throughput"] = _throughput(args, service_ep, service.pid, metrics_url)
            report["service_rss_mb"] = _proc_stats(service.pid)[1] / 2**20
        finally:
            for proc in (service, on_loop, old):
                if proc is not None:
                    proc.terminate()
                    proc.wait(timeout=10)
            if echo.stdin is not None:
                echo.stdin.close()
            echo.terminate()
            echo.wait(timeout=10)
    print(json.dumps(report, indent=2) if args.json else _text(report))
    return 0


def _q(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))]


def _text(report: dict[str, Any]) -> str:
    m = report["machine"]
    lines = [
        f"pepper-pomdp bench: {m['cpus']} CPUs, Python {m['python']}, load average "
        + " ".join(f"{x:.1f}" for x in m["load_average"])
    ]
    lat = report["latency"]
    lines.append(
        f"latency, observation -> command, {lat['samples']} round trips of each kind interleaved, "
        f"{lat['pace_s'] * 1000:g} ms apart:"
    )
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
            p50 = f"{r['p50'] * 1000:7.1f}" if r["p50"] is not None else "      -"
            p99 = f"{r['p99'] * 1000:7.1f}" if r["p99"] is not None else "      -"
            drops = ", ".join(f"{k} {v}" for k, v in r["drops"].items()) or "none"
            lines.append(
                f"  {r['robots']:>6} {r['rate']:>7} {r['sustained']:>11.0f} {p50} {p99} {r['lost']:>6} "
                f"{r['unseen']:>6} {r['cpu_cores']:>5.2f} {r['rss_mb']:>6.0f}  {drops}{'' if r['pass'] else '  <- fails'}"
            )
    lines.append(f"service RSS at the end: {report['service_rss_mb']:.0f} MB")
    return "\n".join(lines)
