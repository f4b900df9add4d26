"""The robot side under hostile input: bounded memory, no traceback, capped connections.

The robot side runs as on the robot (``python -m bridge_naoqi.robot`` from the
checkout): on this machine's Python 3 against the virtual Pepper, and on a
real Python 2.7 without ``qi`` (it then serves the line, saying that the
robot is not connected). Memory and threads are read from
``/proc/<pid>/status``. Before these limits, 300 MiB without a newline grew
the robot side from 36 MB to 345 MB, a line nested 100,000 deep left a
RecursionError in its log and the client unserved, and 300 idle connections
made 617 threads.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from tests.support.line_peer import CHUNK, LinePeer, RobotSide, interpreter_or_skip
from tests.support.naoqi_robot import (
    QI_ENV,
    REPO,
    Recorder,
    command,
    free_port,
    require_qi,
    wait_for,
)
from tests.support.paper import PAPER_ACTIONS
from tests.support.processes import SCALE, Process, serve, service_config, virtual_pepper
from tests.support.zenoh_probe import Probe

pytestmark = pytest.mark.timeout(120)

INTERPRETERS = ["python3", "python2.7"]
CAP = 1 << 20  # line_max_bytes by default
RSS_GROWTH_KIB = 16 * 1024  # the robot side's peak memory may grow by this much under a 300 MiB line
UNTERMINATED = 300 << 20


@pytest.fixture(scope="module")
def pepper_url() -> Iterator[str]:
    """A virtual Pepper with no user, shared by this module's Python 3 robot sides."""
    require_qi()
    url = f"tcp://127.0.0.1:{free_port()}"
    pepper = Process(
        [sys.executable, "-m", "pepper_pomdp.bridge_naoqi.virtual", "--listen", url, "--quiet"],
        ready="ready tcp://",
        timeout=30,
    )
    try:
        yield url
    finally:
        pepper.stop()


@pytest.fixture(params=INTERPRETERS)
def start_robot_side(request: pytest.FixtureRequest) -> Iterator[tuple[str, Callable[..., RobotSide]]]:
    """``(interpreter, start)``: ``start(*settings)`` runs the robot side on each interpreter
    (Python 3 connected to the virtual Pepper) with ``--set`` ``settings``."""
    python = interpreter_or_skip(request.param)
    url = request.getfixturevalue("pepper_url") if request.param == "python3" else "tcp://127.0.0.1:9"
    started: list[RobotSide] = []

    def start(*settings: str) -> RobotSide:
        side = RobotSide(python, url, *settings)
        started.append(side)
        if request.param == "python3":
            side.process.wait_line(lambda line: "robot connected" in line, 20, what="the robot side connected")
        return side

    try:
        yield request.param, start
    finally:
        for side in started:
            side.stop()
    for side in started:
        assert not [line for line in side.log() if "Traceback" in line], "\n".join(side.log()[-40:])


def settled_status(side: RobotSide) -> dict[str, int]:
    """The robot side's status once its memory has stopped growing by itself."""
    time.sleep(0.5)
    return side.status()


def served(side: RobotSide) -> None:
    """A new client gets its hello and a pong."""
    peer = LinePeer(side.port)
    try:
        assert (hello := peer.until("hello")) and hello["max_line"] == CAP, hello
        peer.send({"type": "ping"})
        assert peer.until("pong") == {"type": "pong"}
    finally:
        peer.close()


def test_an_unterminated_300_mib_line_is_refused_in_bounded_memory(start_robot_side, record_property):
    interpreter, start = start_robot_side
    side = start()
    peer = LinePeer(side.port)
    assert peer.until("hello")
    before = settled_status(side)
    sent = [0]

    def stream() -> None:  # 300 MiB in 64 KiB chunks, never held whole
        try:
            while sent[0] < UNTERMINATED:
                peer.sock.sendall(CHUNK)
                sent[0] += len(CHUNK)
        except OSError:
            pass

    streamer = threading.Thread(target=stream, daemon=True)
    t0 = time.monotonic()
    streamer.start()
    error = peer.until("error", 30)
    assert error and error["reason"] == (
        "line longer than 1048576 bytes (the line_max_bytes setting): connection closed"
    ), error
    assert peer.line(10) is None  # and the connection is dropped
    streamer.join(30)
    peer.close()
    after = side.status()
    growth = after["VmHWM"] - before["VmRSS"]
    record_property("sent_mib", round(sent[0] / (1 << 20), 1))
    record_property("peak_growth_kib", growth)
    record_property("refused_in_s", round(time.monotonic() - t0, 3))
    assert growth < RSS_GROWTH_KIB, (before, after)
    served(side)
    dropped = [line for line in side.log() if "dropped: line longer than" in line]
    assert len(dropped) == 1, side.log()[-20:]


# Each bad line, and the start of the reason its error line gives.
BAD_LINES = [
    pytest.param(b"[" * 100_000, "bad line: nested deeper than 32", id="nested-100000-arrays"),
    pytest.param(
        b'{"type": "ping", "x": ' + b'{"a": ' * 100_000, "bad line: nested deeper than 32", id="nested-100000-objects"
    ),
    pytest.param(
        b'{"type": "ping", "x": [' + b"[]," * 20_000 + b"[]]}",
        "bad line: more than 10000 arrays and objects",
        id="many-arrays",
    ),
    pytest.param(
        b'{"type": "ping", "x": [' + b"0," * 500_000 + b"0]}", "bad line: more than 20000 values", id="million-values"
    ),
    pytest.param(b'{"type": "ping", "say": "\xff\xfe"}', "bad line: not UTF-8", id="not-utf-8"),
    pytest.param(b"[1, 2]", "bad line: a line must hold a JSON object, got list", id="array"),
    pytest.param(b'"ping"', "bad line: a line must hold a JSON object", id="string"),
    pytest.param(b"nope", "bad line: not JSON", id="not-json"),
    pytest.param(
        b'{"type": "ping", "n": ' + b"7" * 1_000_000 + b"}",
        "bad line: not JSON: a number of more than 100 characters",
        id="million-digits",
    ),
    pytest.param(b'{"type": "ping", "n": 1e999}', "bad line: not JSON: a number out of range", id="1e999"),
    pytest.param(b'{"type": "ping", "n": NaN}', "bad line: not JSON: NaN is not a JSON number", id="nan"),
    pytest.param(b'{"type": "' + b"t" * 100_000 + b'"}', "bad line: unknown message type", id="long-type"),
    pytest.param(
        b'{"type": "cmd", "command": {"id": "' + b"i" * 100_000 + b'", "say": "hi"}}',
        "`cmd`: an `id` of more than 200 characters",
        id="long-id",
    ),
    pytest.param(b'{"type": "cmd", "command": [1]}', "`cmd` needs a `command` object", id="cmd-list"),
    pytest.param(b'{"type": "idle", "posture": {"a": 1}}', "`idle` takes a `posture` name", id="idle-dict"),
    pytest.param(
        b'{"type": "idle", "posture": "' + b"p" * 100_000 + b'"}',
        "`idle` takes a `posture` name",
        id="idle-long-posture",
    ),
    pytest.param(
        b'{"type": "vocabulary", "words": [' + b"1," * 2000 + b"1]}",
        "`vocabulary` needs `words`, a list of phrases: a vocabulary phrase must be a string",
        id="words-not-strings",
    ),
    pytest.param(
        json.dumps({"type": "vocabulary", "words": [f"w{i}" for i in range(5000)]}).encode(),
        "`vocabulary` needs `words`, a list of phrases: a vocabulary of more than 1000 phrases",
        id="too-many-phrases",
    ),
]


def test_bad_lines_get_an_error_line_and_the_client_stays_served(start_robot_side, record_property):
    interpreter, start = start_robot_side
    side = start()
    peer = LinePeer(side.port)
    try:
        assert peer.until("hello")
        slowest = 0.0
        for param in BAD_LINES:
            line, reason = param.values
            t0 = time.monotonic()
            peer.send(line)
            error = peer.until("error", 10)
            slowest = max(slowest, time.monotonic() - t0)
            assert error is not None, f"{param.id}: the connection was closed"
            assert str(error["reason"]).startswith(reason), (param.id, error)
            assert len(error["reason"]) < 400, param.id
            peer.send({"type": "ping"})  # still served
            assert peer.until("pong", 5) == {"type": "pong"}, param.id
        record_property("slowest_reply_s", round(slowest, 3))
        assert slowest < 3.0
    finally:
        peer.close()
    served(side)
    logged = [line for line in side.log() if "WARNING bridge_naoqi.robot.server" in line]
    # one line each for the first ten, one saying the rest are counted, then the count when it goes
    assert len(logged) == 11, "\n".join(logged)
    assert all(len(line) < 500 for line in side.log())
    more = f"({len(BAD_LINES) - 10} more bad lines)"
    assert wait_for(lambda: any(more in line for line in side.log()), 5.0), side.log()[-5:]


@pytest.mark.parametrize("interpreter", INTERPRETERS)
def test_300_connections_are_capped_and_the_pc_side_is_still_served(interpreter, request, record_property):
    from pepper_pomdp.bridge_naoqi.robot.lineproto import LineProtoLink

    python = interpreter_or_skip(interpreter)
    url = request.getfixturevalue("pepper_url") if interpreter == "python3" else "tcp://127.0.0.1:9"
    side = RobotSide(python, url)
    rec = Recorder()
    pc = LineProtoLink("127.0.0.1", side.port, reconnect_initial_s=0.05, reconnect_max_s=0.2)
    peers: list[LinePeer] = []
    try:
        pc.start(rec.on_observation, rec.on_result, rec.on_state)
        want = "connected" if interpreter == "python3" else "disconnected"
        assert wait_for(lambda: rec.states and rec.states[-1][0] == want, 20), rec.states
        assert side.process.wait_line(lambda line: "is the PC side" in line, 5)  # its first line claims it
        before = side.status()

        peers = [LinePeer(side.port, timeout=10) for _ in range(300)]
        first = [peer.line(10) for peer in peers]
        watchers = [p for p, m in zip(peers, first, strict=True) if m and m["type"] == "hello"]
        refused = [p for p, m in zip(peers, first, strict=True) if m and m["type"] == "error"]
        assert len(watchers) == 3 and len(refused) == 297, [m for m in first if m][:5]
        reason = next(m for m in first if m and m["type"] == "error")["reason"]
        assert reason.startswith("the robot side serves 4 clients at a time"), reason
        assert all(p.line(5) is None for p in refused)  # each closed after its error line
        during = side.status()
        record_property("threads_before", before["Threads"])
        record_property("threads_with_300_connections", during["Threads"])
        assert during["Threads"] <= before["Threads"] + 2 * 3 + 2, (before, during)

        # the PC side is still served, and still the only one
        pc.execute(command("after-flood", say="Hello."))
        final = "done" if interpreter == "python3" else "rejected"
        assert rec.result("after-flood", final), rec.results
        watchers[0].send({"type": "ping"})
        assert watchers[0].until("pong") == {"type": "pong"}
        watchers[1].send({"type": "stop"})  # a second PC side
        error = watchers[1].until("error")
        assert error and error["reason"].startswith("another PC side is connected"), error
        assert watchers[1].line(5) is None
        refusals = [line for line in side.log() if "refused" in line and "WARNING" in line]
        assert len(refusals) == 1, refusals  # one log line for the burst
    finally:
        for peer in peers:
            peer.close()
        pc.close()
        side.stop()
    assert not [line for line in side.log() if "Traceback" in line]


def test_a_place_is_kept_for_the_pc_side(start_robot_side):
    """Watchers cannot shut the PC side out: while none is connected, the last place is kept
    for a connection whose first line claims it."""
    interpreter, start = start_robot_side
    side = start("line_watchers=1")
    peers: list[LinePeer] = []
    try:
        watcher = LinePeer(side.port)
        peers.append(watcher)
        assert watcher.until("hello")
        kept = "1 watchers are connected (the line_watchers setting) and the last place is kept for the PC side"
        pinger = LinePeer(side.port)  # takes the kept place, then does not claim it
        peers.append(pinger)
        assert pinger.until("hello")
        pinger.send({"type": "ping"})
        error = pinger.until("error")
        assert error and error["reason"].startswith(kept), error
        assert pinger.line(5) is None

        silent = LinePeer(side.port)
        peers.append(silent)
        assert silent.until("hello")
        t0 = time.monotonic()
        error = silent.until("error", 10)
        assert error and error["reason"].startswith(kept) and "did not claim within 5 s" in error["reason"], error
        assert 4.5 < time.monotonic() - t0 < 8.0

        pc = LinePeer(side.port)
        peers.append(pc)
        assert pc.until("hello")
        pc.send({"type": "ping", "role": "pc"})
        assert pc.until("pong") == {"type": "pong"}
        refused = LinePeer(side.port)  # the PC side and one watcher: full
        peers.append(refused)
        error = refused.line()
        assert error and error["reason"].startswith("the robot side serves 2 clients at a time"), error
        watcher.send({"type": "ping", "role": "pc"})  # a watcher that would be a second PC side
        error = watcher.until("error")
        assert error and error["reason"].startswith("another PC side is connected"), error
        pc.send({"type": "stop"})  # the PC side is still served
        pc.send({"type": "ping"})
        assert pc.until("pong") == {"type": "pong"}
    finally:
        for peer in peers:
            peer.close()


def test_an_idle_client_is_dropped_and_the_pc_side_keeps_alive(start_robot_side):
    from pepper_pomdp.bridge_naoqi.robot.lineproto import LineProtoLink

    interpreter, start = start_robot_side
    side = start("line_idle_s=2")
    rec = Recorder()
    pc = LineProtoLink("127.0.0.1", side.port).start(rec.on_observation, rec.on_result, rec.on_state)
    idle = LinePeer(side.port)
    try:
        hello = idle.until("hello")
        assert hello and hello["idle_s"] == 2.0
        t0 = time.monotonic()
        error = idle.until("error", 5)
        assert error and error["reason"].startswith("nothing received for 2 s"), error
        assert 1.9 < time.monotonic() - t0 < 5.0
        assert idle.line(5) is None
        time.sleep(4.0)  # twice the idle time: the PC side's pings keep it
        connected = [line for line in side.log() if "line client" in line and line.endswith("connected")]
        assert len(connected) == 2, connected  # the PC side once, the idle one once
        assert pc.ping()
    finally:
        idle.close()
        pc.close()


# libqi logging as it does by default, onto stdout: none of it may reach the protocol's lines
NOISY_QI = {k: v for k, v in QI_ENV.items() if k != "QI_LOG_LEVEL"}


@pytest.mark.parametrize("interpreter", INTERPRETERS)
def test_over_stdio_bad_lines_are_answered_and_an_endless_line_ends_it(interpreter, request, tmp_path):
    python = interpreter_or_skip(interpreter)
    url = request.getfixturevalue("pepper_url") if interpreter == "python3" else "tcp://127.0.0.1:9"
    log = tmp_path / "stderr.log"
    with log.open("wb") as stderr:
        proc = subprocess.Popen(
            [python, "-B", "-m", "bridge_naoqi.robot", "--url", url, "--stdio"],
            cwd=REPO,
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=stderr,
            env=NOISY_QI,
        )
    try:
        assert json.loads(proc.stdout.readline())["type"] == "hello"

        def reply(line: bytes) -> dict[str, object]:
            proc.stdin.write(line + b"\n")
            proc.stdin.flush()
            while True:
                message = json.loads(proc.stdout.readline())
                if message["type"] in ("error", "pong"):
                    return dict(message)

        assert reply(b"[" * 100_000) == {"type": "error", "reason": "bad line: nested deeper than 32"}
        assert str(reply(b'{"type": "ping", "n": ' + b"9" * 1_000_000 + b"}")["reason"]).startswith(
            "bad line: not JSON: a number of more than 100 characters"
        )
        assert reply(b'{"type": "ping"}') == {"type": "pong"}
        try:
            for _ in range(UNTERMINATED // len(CHUNK)):
                proc.stdin.write(CHUNK)
        except BrokenPipeError:
            pass
        rest = [json.loads(line) for line in proc.stdout]
        assert rest[-1] == {
            "type": "error",
            "reason": "line longer than 1048576 bytes (the line_max_bytes setting): connection closed",
        }, rest
        assert proc.wait(20) == 0
    finally:
        proc.kill()
        proc.wait()
        for pipe in (proc.stdin, proc.stdout):
            try:
                pipe.close()
            except BrokenPipeError:
                pass
    assert "Traceback" not in log.read_text()


def test_the_bus_side_sends_no_line_longer_than_the_robot_side_reads(start_robot_side):
    from pepper_pomdp.bridge_naoqi.robot.lineproto import LineProtoLink

    interpreter, start = start_robot_side
    side = start("line_max_bytes=4096")
    rec = Recorder()
    pc = LineProtoLink("127.0.0.1", side.port).start(rec.on_observation, rec.on_result, rec.on_state)
    try:
        assert wait_for(lambda: pc.hello and rec.states, 10)
        assert pc.hello["max_line"] == 4096
        pc.execute(command("long", say="word " * 2000))
        rejected = rec.result("long", "rejected")
        assert rejected and rejected[2].startswith("a command of 10"), rejected
        assert rejected[2].endswith("bytes, more than the robot side reads (4096)")
        pc.execute(command("short", say="Hello."))
        assert rec.result("short", "done" if interpreter == "python3" else "rejected")
        assert len([line for line in side.log() if "line client" in line and line.endswith("connected")]) == 1
    finally:
        pc.close()


def test_the_pc_side_gets_in_through_a_flood_and_plays_the_paper(tmp_path, record_property):
    """300 connections made before the PC side: the place kept for it lets ``pepper-bridge
    --robot-side`` in (once the connection in it has not claimed it), and the paper's six
    actions come; the robot side's threads stay bounded."""
    import qi

    require_qi()
    endpoint, qi_port = f"tcp/127.0.0.1:{free_port()}", free_port()
    started: list[Process] = []
    probe: Probe | None = None
    side: RobotSide | None = None
    peers: list[LinePeer] = []
    try:
        config = service_config(tmp_path / "service.toml")
        started.append(serve("--config", str(config), "--listen", endpoint))
        probe = Probe(endpoint)
        pepper = virtual_pepper(qi_port, scenario=None)
        started.append(pepper)
        side = RobotSide(sys.executable, f"tcp://127.0.0.1:{qi_port}")
        side.process.wait_line(lambda line: "robot connected" in line, 20, what="the robot side connected")
        before = side.status()

        peers = [LinePeer(side.port, timeout=10) for _ in range(300)]
        first = [peer.line(10) for peer in peers]
        kinds = [m["type"] if m else None for m in first]
        assert kinds.count("hello") == 4 and kinds.count("error") == 296, kinds  # 3 watchers, the kept place
        t0 = time.monotonic()
        bridge = str(Path(sys.executable).with_name("pepper-bridge"))
        started.append(
            Process(
                [bridge, "--robot", "pepper", "--robot-side", f"127.0.0.1:{side.port}", "--connect", endpoint],
                ready="bridge ready",
                timeout=30,
            )
        )
        side.process.wait_line(lambda line: "is the PC side" in line, 20, what="the bridge taking the PC side")
        record_property("pc_side_in_after_s", round(time.monotonic() - t0, 2))
        during = side.status()
        record_property("threads", f"{before['Threads']} -> {during['Threads']}")
        assert during["Threads"] <= before["Threads"] + 2 * 4 + 2, (before, during)

        session = qi.Session()
        session.connect(f"tcp://127.0.0.1:{qi_port}")
        try:
            session.service("VirtualPepperControl").play("paper", SCALE)
        finally:
            session.close()
        pepper.wait_line(lambda line: '.say("Goodbye.")' in line, 60, what="the goodbye")
        deadline = time.monotonic() + 10
        while len(probe.actions("pepper")) < len(PAPER_ACTIONS) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert probe.actions("pepper") == PAPER_ACTIONS
        kept = [peer for peer, kind in zip(peers, kinds, strict=True) if kind == "hello"][3]
        error = kept.until("error", 1)  # the connection that took the kept place and did not claim it
        assert error and "did not claim within 5 s" in error["reason"], error
    finally:
        for peer in peers:
            peer.close()
        if side is not None:
            side.stop()
        for process in reversed(started):
            process.stop()
        if probe is not None:
            probe.close()
    assert side is not None and not [line for line in side.log() if "Traceback" in line]


# --- the bus side's reader of robot lines -------------------------------------------

CLIENT = """
import json, sys, threading, time
from pepper_pomdp.bridge_naoqi.robot.lineproto import LineProtoLink

def status():
    fields = dict(line.split(":", 1) for line in open("/proc/self/status") if ":" in line)
    return {k: int(fields[k].split()[0]) for k in ("VmRSS", "VmHWM")}

lost = threading.Event()
states = []
def on_state(state, reason):
    states.append(reason)
    if "robot side link lost" in reason:
        lost.set()
link = LineProtoLink("127.0.0.1", int(sys.argv[1]), reconnect_initial_s=5, reconnect_max_s=5)
link.start(lambda obs: None, None, on_state)
while link.hello is None:
    time.sleep(0.01)
before = status()
print(json.dumps({"before": before}), flush=True)
lost.wait(60)
print(json.dumps({"after": status(), "reason": states[-1]}), flush=True)
link.close()
"""


def test_the_bus_side_drops_a_robot_side_that_sends_an_endless_line(record_property):
    server = socket.create_server(("127.0.0.1", 0))
    port = server.getsockname()[1]
    client = subprocess.Popen(
        [sys.executable, "-c", CLIENT, str(port)], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        server.settimeout(20)
        conn, _ = server.accept()
        conn.sendall(b'{"type": "hello", "protocol": 1, "url": "tcp://x"}\n')
        before = json.loads(client.stdout.readline())["before"]
        sent = 0
        try:
            while sent < UNTERMINATED:
                conn.sendall(CHUNK)
                sent += len(CHUNK)
        except OSError:
            pass
        report = json.loads(client.stdout.readline())
        conn.close()
        client.wait(20)
    finally:
        client.kill()
        client.wait()
        server.close()
    stderr = client.stderr.read()
    client.stdout.close()
    client.stderr.close()
    growth = report["after"]["VmHWM"] - before["VmRSS"]
    record_property("sent_mib", round(sent / (1 << 20), 1))
    record_property("peak_growth_kib", growth)
    assert "line longer than 1048576 bytes" in report["reason"], report
    assert sent < UNTERMINATED  # it stopped reading
    assert growth < RSS_GROWTH_KIB, (before, report)
    assert "Traceback" not in stderr
    assert stderr.count("line longer than") == 1, stderr  # one log line
