"""The robot side in its own processes: the watchdog against a hung robot, Python 2.7, the line protocol."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.support.naoqi_robot import (
    FAST,
    QI_ENV,
    REPO,
    ROBOT_MODULES,
    Recorder,
    command,
    free_port,
    python27,
    start_link,
    wait_for,
)


def robot_command(url):
    """The command line of a robot in its own process: the virtual Pepper, else ``--serve``."""
    try:
        import pepper_pomdp.bridge_naoqi.virtual.cli  # noqa: F401
    except ImportError:
        return [sys.executable, "-m", "tests.support.naoqi_robot", "--serve", url], b"ready"
    return [sys.executable, "-m", "pepper_pomdp.bridge_naoqi.virtual", "--listen", url, "--quiet"], (
        b"ready " + url.encode()
    )


@pytest.fixture
def robot_process(qi_module):
    url = f"tcp://127.0.0.1:{free_port()}"
    argv, ready = robot_command(url)
    proc = subprocess.Popen(argv, stdout=subprocess.PIPE, cwd=REPO, env=QI_ENV)
    try:
        assert proc.stdout.readline().strip() == ready
        yield proc, url
    finally:
        try:
            os.kill(proc.pid, signal.SIGCONT)
        except ProcessLookupError:
            pass
        proc.kill()
        proc.wait()
        proc.stdout.close()


def test_watchdog_catches_a_hung_robot(robot_process, record_property):
    proc, url = robot_process
    link, rec = start_link(url, touch=False)
    try:
        os.kill(proc.pid, signal.SIGSTOP)
        t0 = time.monotonic()
        assert wait_for(lambda: rec.states[-1][0] == "disconnected", 3.0), rec.states
        caught = time.monotonic() - t0
        assert "watchdog" in rec.states[-1][1]
        budget = FAST["watchdog_period_s"] + FAST["watchdog_timeout_s"]
        assert caught < budget + 1.0, caught
        link.execute(command("c-hung", say="hello?"))
        assert rec.result("c-hung", "rejected")
        os.kill(proc.pid, signal.SIGCONT)
        t0 = time.monotonic()
        assert link.wait_state("connected", 5.0)
        record_property("hang_caught_s", round(caught, 3))
        record_property("reconnect_after_hang_s", round(time.monotonic() - t0, 3))
    finally:
        link.close()


def test_vermin_says_python_2_7_and_3():
    vermin = shutil.which("vermin") or str(Path(sys.executable).with_name("vermin"))
    if not Path(vermin).exists():
        pytest.skip("vermin is not installed")
    proc = subprocess.run(
        [
            vermin,
            "-t=2.7-",
            "-t=3-",
            "--violations",
            "--no-tips",
            "bridge_naoqi/robot",
            "bridge_naoqi/__init__.py",
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr


def test_every_robot_module_imports_under_python_2_7_without_qi():
    interpreter = python27()
    if interpreter is None:
        pytest.skip("no Python 2.7 interpreter (pyenv prefix 2.7.18 / python2.7)")
    script = (
        "import sys\n"
        "sys.modules['qi'] = None  # importing qi must not be needed\n"
        "import importlib\n"
        "for name in sys.argv[1:]:\n"
        "    importlib.import_module(name)\n"
        "from bridge_naoqi.robot import events\n"
        "assert events.word_recognized(['<...> hi <...>', 0.9]) == {'text': u'hi', 'confidence': 0.9}\n"
        "print('ok %d' % (len(sys.argv) - 1))\n"
    )
    proc = subprocess.run(
        [interpreter, "-B", "-c", script, "bridge_naoqi", *ROBOT_MODULES],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == f"ok {len(ROBOT_MODULES) + 1}"


def test_line_server_runs_under_python_2_7(qi_module):
    """The robot side's server on Python 2.7 (no qi there: it says so and rejects commands)."""
    from pepper_pomdp.bridge_naoqi.robot.lineproto import LineProtoLink

    interpreter = python27()
    if interpreter is None:
        pytest.skip("no Python 2.7 interpreter (pyenv prefix 2.7.18 / python2.7)")
    argv = [interpreter, "-B", "-m", "bridge_naoqi.robot", "--listen", "127.0.0.1:0"]
    argv += ["--vocabulary", "hello", "--set", "reconnect_max_s=0.5"]
    proc = subprocess.Popen(argv, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
    try:
        ready = json.loads(proc.stdout.readline())
        rec = Recorder()
        asr: list[dict[str, object]] = []
        client = LineProtoLink("127.0.0.1", ready["port"]).start(
            rec.on_observation, rec.on_result, rec.on_state, asr.append
        )
        try:
            assert wait_for(lambda: client.hello and rec.states, 5.0)
            assert client.hello["protocol"] == 1
            assert rec.states[0][0] == "disconnected" and "qi" in rec.states[0][1]
            client.execute(command("p1", say="h\u00e9llo"))
            assert rec.result("p1", "rejected")[2] == "robot not connected"
            assert wait_for(lambda: asr and asr[-1]["words"] == 1)  # --vocabulary hello; NAOqi unknown
            client.set_vocabulary(["hello", "th\u00e9 end"])  # the PC side's words replace the robot's
            assert wait_for(lambda: asr[-1]["words"] == 2), asr
            assert asr[-1]["state"] == "unknown"
        finally:
            client.close()
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(10)
        proc.stdout.close()
    assert proc.returncode == 0


# --- the line protocol end to end ---------------------------------------------------


def test_line_protocol_end_to_end(robot):
    from pepper_pomdp.bridge_naoqi.robot.lineproto import LineProtoLink

    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "pepper_pomdp.bridge_naoqi.robot",
            "--url",
            robot.url,
            "--listen",
            "127.0.0.1:0",
            "--vocabulary",
            "hello,goodbye",
            *(f"--set={k}={json.dumps(v)}" for k, v in FAST.items()),
        ],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        env=QI_ENV,
    )
    try:
        ready = json.loads(proc.stdout.readline())
        assert ready["type"] == "listening" and ready["host"] == "127.0.0.1"
        rec = Recorder()
        client = LineProtoLink("127.0.0.1", ready["port"])
        client.start(rec.on_observation, rec.on_result, rec.on_state)
        try:
            assert wait_for(lambda: client.connected, 5.0), rec.states
            assert client.hello["protocol"] == 1
            assert wait_for(lambda: robot.calls("ALSpeechRecognition.subscribe"))
            robot.raise_event("WordRecognized", ["<...> goodbye <...>", 0.8])
            robot.raise_event("RearTactilTouched", 1.0)
            assert wait_for(lambda: len(rec.observations) == 2)
            assert rec.of("speech")[0]["text"] == "goodbye"
            assert rec.of("touch")[0]["sensor"] == "RearTactilTouched"

            client.execute(command("l1", say="over the line"))
            assert rec.result("l1", "done")
            assert rec.statuses("l1") == ["started", "done"]
            assert robot.calls("ALTextToSpeech.say") == [("over the line",)]

            client.execute(command("l2", say="long line"))
            assert rec.result("l2", "started")
            client.stop_current()
            assert rec.result("l2", "failed")[2] == "stopped"
            client.go_idle("Crouch")
            assert wait_for(lambda: ("Crouch", 0.5) in robot.calls("ALRobotPosture.goToPosture"))

            robot.stop()
            assert wait_for(lambda: rec.states[-1][0] == "disconnected", 3.0)
            client.execute(command("l3", say="nobody"))
            assert rec.result("l3", "rejected")
        finally:
            client.close()
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(10)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
            proc.stdout.close()
    assert proc.returncode == 0


def test_line_protocol_over_stdio(robot):
    from pepper_pomdp.bridge_naoqi.robot.lineproto import LineProtoLink

    argv = [sys.executable, "-m", "pepper_pomdp.bridge_naoqi.robot", "--url", robot.url, "--stdio"]
    argv += [f"--set={k}={json.dumps(v)}" for k, v in FAST.items()]
    rec = Recorder()
    client = LineProtoLink(command=argv).start(rec.on_observation, rec.on_result, rec.on_state)
    try:
        assert wait_for(lambda: client.connected, 5.0), rec.states
        robot.raise_event("HandRightBackTouched", 1.0)
        assert wait_for(lambda: rec.of("touch"))
        assert rec.of("touch")[0]["sensor"] == "HandRightBackTouched"
        client.execute(command("s1", say="through a pipe"))
        assert rec.result("s1", "done")
        assert robot.calls("ALTextToSpeech.say") == [("through a pipe",)]
        process = client._transport.process
    finally:
        client.close()
    assert process.returncode == 0


def test_a_command_in_flight_fails_when_the_line_goes_down(robot):
    from pepper_pomdp.bridge_naoqi.robot.lineproto import LineProtoLink

    argv = [sys.executable, "-m", "pepper_pomdp.bridge_naoqi.robot", "--url", robot.url, "--stdio"]
    argv += [f"--set={k}={json.dumps(v)}" for k, v in FAST.items()]
    rec = Recorder()
    client = LineProtoLink(command=argv, reconnect_initial_s=5.0).start(rec.on_observation, rec.on_result, rec.on_state)
    try:
        assert wait_for(lambda: client.connected, 5.0), rec.states
        client.execute(command("f1", say="long sentence, said until stopped"))
        assert rec.result("f1", "started")
        client._transport.process.kill()  # the robot side dies mid-sentence
        failed = rec.result("f1", "failed")
        assert failed is not None, (rec.results, rec.states)
        assert "robot side link lost" in failed[2]
    finally:
        client.close()
