"""The helper processes of ``pepper-pomdp bench`` (echo, load), what it reads of a service, and one service's figures.

The load runs as two processes, so that neither the sending nor the receiving
waits for the other's GIL: a sender that puts observation i (robot i mod N) at
start + i/rate, and a receiver that takes the commands from a zenoh channel,
each robot's k-th command answering its k-th observation after the start. A
command's lag is its arrival less the time its observation was due: a sender
falling behind its schedule counts as lag too. A command for a turn the
receiver has already had a command for (the same robot and turn number, from
another service or delivered twice) is counted as duplicated and matched to
nothing. Both halves connect to every service they are given.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import threading
import time
import urllib.request
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TypeVar

__all__ = [
    "ECHO",
    "LIGHT_ROBOTS",
    "counters",
    "drops_during",
    "free_port",
    "light_load",
    "load",
    "metrics_up",
    "passed",
    "peer",
    "proc_stats",
    "quantile",
    "round_trips",
    "scrape",
    "settled",
    "stages",
    "step_outcome",
    "throughput",
]

T = TypeVar("T")

#: Seconds between two refreshes of the service's metrics (its housekeeping period).
METRICS_REFRESH = 1.0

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

# Both halves: their arguments and a peer session connected to the services only
# (the first argument: their endpoints, a JSON list).
LOAD_COMMON = """
import json, re, sys, threading, time
import zenoh
endpoints, robots, rate, duration, prefix, start = sys.argv[1], int(sys.argv[2]), float(sys.argv[3]), \\
    float(sys.argv[4]), sys.argv[5], float(sys.argv[6])
c = zenoh.Config()
for k, v in {"mode": '"peer"', "scouting/multicast/enabled": "false", "scouting/gossip/enabled": "false",
             "connect/endpoints": endpoints}.items():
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
turns = [set() for _ in range(robots)]  # the turns each robot has had a command for
lags = []
early = [0]  # answers to the warm-up, counted for the commands the service made
duplicated = [0]
TURN = re.compile(rb'"turn":\\s*(\\d+)')
STAMP = re.compile(rb'"stamp":\\s*([0-9.eE+-]+)')
def receive(handler):
    try:
        while True:
            sample = handler.recv()
            now = time.time()
            key = str(sample.key_expr)
            name = key[7:key.index("/", 7)]
            if not name.startswith(prefix) or not name[len(prefix):].isdigit():
                continue  # another robot's
            r = int(name[len(prefix):])
            payload = sample.payload.to_bytes()
            turn = TURN.search(payload)
            if turn is not None:
                if turn[1] in turns[r]:
                    duplicated[0] += 1  # a second command for a turn: matched to nothing
                    continue
                turns[r].add(turn[1])
            made = STAMP.search(payload)  # when the service made it: late on a busy host, it is still the warm-up's
            if now < start or made is not None and float(made[1]) < start:
                early[0] += 1  # an answer to the warm-up
                continue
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
    time.sleep(0.2 if len(lags) >= total else 0.0)  # a duplicate of the last commands, if one comes
    sub.undeclare()
    thread.join(5)
    ordered = sorted(lags)
    q = lambda x: ordered[min(len(ordered) - 1, int(x * len(ordered)))] if ordered else None
    print(json.dumps({"received": len(ordered), "early": early[0], "duplicated": duplicated[0], "p50": q(0.5),
                      "p99": q(0.99), "max": ordered[-1] if ordered else None}), flush=True)
"""
)


def load(
    endpoints: str | Sequence[str],
    robots: int,
    rate: float,
    duration: float,
    prefix: str = "b",
    service_pids: Sequence[int] = (),
    lead: float = 2.5,
) -> dict[str, Any]:
    """Offer ``rate`` observations/s over ``robots`` robots for ``duration`` s to the services at
    ``endpoints``, ``lead`` s from now; what came back.

    With ``service_pids``, also each one's CPU seconds while the load was offered (``cpu_seconds``)
    and, for the first, its CPU in cores (``cpu_cores``).
    """
    start = time.time() + lead  # both processes connected, and the warm-up answered, by then
    listed = [endpoints] if isinstance(endpoints, str) else list(endpoints)
    args = [json.dumps(listed), str(robots), str(rate), str(duration), prefix, repr(start)]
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
    cpu_seconds: list[float] = []
    if service_pids:
        time.sleep(max(0.0, start - time.time()))
        cpu0 = [proc_stats(pid)[0] for pid in service_pids]
        time.sleep(max(0.0, start + duration - time.time()))
        cpu_seconds = [proc_stats(pid)[0] - c for pid, c in zip(service_pids, cpu0, strict=True)]
    sent_out, sent_err = sender.communicate(timeout=duration + 120)
    out, err = receiver.communicate(timeout=duration + 120)
    if sender.returncode != 0 or receiver.returncode != 0:
        raise RuntimeError(f"the load generator failed: {(sent_err + err).strip()[-500:]}")
    return {
        **json.loads(sent_out.strip().splitlines()[-1]),
        **json.loads(out.strip().splitlines()[-1]),
        "cpu_seconds": cpu_seconds,
        "cpu_cores": cpu_seconds[0] / duration if cpu_seconds else None,
    }


def peer(connect: list[str]) -> Any:
    import zenoh

    config = zenoh.Config()
    config.insert_json5("mode", '"peer"')
    config.insert_json5("scouting/multicast/enabled", "false")
    config.insert_json5("scouting/gossip/enabled", "false")  # each process meets only those it names
    config.insert_json5("connect/endpoints", json.dumps(connect))
    return zenoh.open(config)


def free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def proc_stats(pid: int) -> tuple[float, int]:
    """(CPU seconds used so far, RSS bytes) of a process, from /proc."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    cpu = (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    rss = int(fields[21]) * os.sysconf("SC_PAGE_SIZE")
    return cpu, rss


def settled(read: Callable[[], T]) -> T:
    """``read()`` once the metrics it reads have caught up: the same in two refreshes running."""
    last = None
    for _ in range(5):
        time.sleep(METRICS_REFRESH + 0.1)
        now = read()
        if now == last:
            break
        last = now
    return now


def metrics_up(url: str, proc: subprocess.Popen[Any], timeout: float = 60.0) -> bool:
    """Whether the metrics at ``url`` answer within ``timeout`` (False: ``proc`` exited, or no answer)."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            scrape(url)
            return True
        except OSError:
            if time.monotonic() > deadline or proc.poll() is not None:
                return False
            time.sleep(0.1)


def step_outcome(result: dict[str, Any], made: int) -> dict[str, Any]:
    """What a load step gives, whatever serves it: received, lags, lost and unseen.

    ``made`` is the commands the services say they made for the load's robots during the step."""
    lost = result["sent"] - result["received"]
    return {
        "sent": result["sent"],
        "received": result["received"],
        "sustained": result["received"] / result["send_seconds"],
        "p50": result["p50"],
        "p99": result["p99"],
        "lost": lost,
        # Commands a service made that never reached the load: lost in zenoh, counted by nobody.
        "unseen": made - result["received"] - result["early"] - result["duplicated"],
    }


def passed(outcome: dict[str, Any], max_lag: float) -> bool:
    """A step passes when nothing was lost and the p99 lag is within ``max_lag``."""
    return outcome["lost"] == 0 and outcome["p99"] is not None and outcome["p99"] <= max_lag


def drops_during(before: dict[str, float], after: dict[str, float]) -> dict[str, int]:
    """The drops and refusals by cause between two readings of ``counters``, those that moved."""
    return {k: int(v - before.get(k, 0.0)) for k, v in after.items() if v - before.get(k, 0.0)}


def counters(url: str, robots: int = 0, prefix: str = "b") -> tuple[dict[str, float], float]:
    """From the service's metrics: drops and refusals summed over robots, by cause; the commands
    made for the load's robots (``{prefix}0`` to ``{prefix}{robots - 1}``)."""
    drops, commands, _served = scrape(url, robots, prefix)
    return drops, commands


def scrape(url: str, robots: int = 0, prefix: str = "b") -> tuple[dict[str, float], float, frozenset[str]]:
    """``counters``, and the robots the service serves (those its metrics have a count of observations for)."""
    drops: dict[str, float] = {}
    commands = 0.0
    served: set[str] = set()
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
            elif line.startswith('pepper_pomdp_observations_total{robot="'):
                served.add(line[len('pepper_pomdp_observations_total{robot="') :].split('"', 1)[0])
    return drops, commands, frozenset(served)


def quantile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))]


# --- one service's figures -------------------------------------------------------------------


def round_trips(session: Any, samples: int, pace: float, compare: bool) -> dict[str, list[float]]:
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


def stages(samples: int) -> dict[str, float]:
    """Medians (µs) of what the service does per turn, in this process, without a bus."""
    import asyncio

    import zenoh

    from pepper_pomdp.app import DialogueService
    from pepper_pomdp.brain import load_brain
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
        assert any(keys.parse(p.key).channel == "cmd" for p in out) or i == 0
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


def light_load(new_ep: str, new_pid: int, old_ep: str, old_pid: int, rounds: int = 2) -> dict[str, Any]:
    """Both services at 100 obs/s over 250 robots, in turn: the CPU an idle fleet costs."""
    out: dict[str, Any] = {"robots": LIGHT_ROBOTS, "rate": 100, "after": [], "before": []}
    for _ in range(rounds):
        for name, endpoint, pid, prefix in (("after", new_ep, new_pid, "b"), ("before", old_ep, old_pid, "o")):
            result = load(endpoint, LIGHT_ROBOTS, 100, 3, prefix, service_pids=[pid])
            out[name].append(
                {
                    "cpu_cores": result["cpu_cores"],
                    "p50": result["p50"],
                    "p99": result["p99"],
                    "lost": result["sent"] - result["received"],
                }
            )
    return out


def throughput(args: argparse.Namespace, endpoint: str, service_pid: int, metrics_url: str) -> list[dict[str, Any]]:
    rows: list[dict[str, Any]] = []
    time.sleep(1.5)  # the latency's round trips counted in the metrics first (they refresh each second)
    for robots in args.robots:
        for rate in sorted(args.rates):
            before_drops, before_made = counters(metrics_url, robots)
            result = load(endpoint, robots, rate, args.duration, service_pids=[service_pid])
            rss = proc_stats(service_pid)[1]
            after_drops, after_made = settled(lambda: counters(metrics_url, robots))  # noqa: B023
            outcome = step_outcome(result, int(after_made - before_made))
            ok = passed(outcome, args.max_lag)
            rows.append(
                {
                    "robots": robots,
                    "rate": rate,
                    **outcome,
                    "drops": drops_during(before_drops, after_drops),
                    "cpu_cores": result["cpu_cores"],
                    "rss_mb": rss / 2**20,
                    "pass": ok,
                }
            )
            if not ok:
                break
    return rows
