"""The service as an operator runs it: `serve`, `inject`, `zenoh put` and `watch`, as processes."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.support.zenoh_probe import free_port

BIN = Path(sys.executable).parent


def pepper(*args: str) -> list[str]:
    return [sys.executable, "-m", "pepper_pomdp", *args]


def start_service(tmp_path: Path) -> tuple[str, subprocess.Popen[str]]:
    """`pepper-pomdp serve` on a free loopback port, once it says it is ready."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = tmp_path / "service.toml"
    config.write_text(f'robots = ["*"]\n[zenoh]\nlisten = ["{endpoint}"]\n[log]\nformat = "json"\n')
    proc = subprocess.Popen(
        pepper("serve", "--config", str(config)), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    assert proc.stderr is not None
    for line in proc.stderr:
        if '"service ready"' in line:
            return endpoint, proc
    raise AssertionError(f"the service did not start: {proc.wait()}")


@pytest.fixture
def served(tmp_path: Path) -> Iterator[tuple[str, subprocess.Popen[str]]]:
    endpoint, proc = start_service(tmp_path)
    try:
        yield endpoint, proc
    finally:
        if proc.poll() is None:
            proc.kill()
        proc.communicate(timeout=10)  # reap and close the pipes


def test_inject_zenoh_put_and_watch_drive_the_service(served: tuple[str, subprocess.Popen[str]]) -> None:
    endpoint, proc = served
    watch = subprocess.Popen(
        pepper("watch", "r7", "--count", "4", "--connect", endpoint),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    time.sleep(1.0)
    done = subprocess.run(
        pepper("inject", "r7", "distance", '{"band": "far"}', "--connect", endpoint),
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert done.returncode == 0, done.stderr
    assert "published on pepper/r7/obs/distance" in done.stdout
    zenoh_cli = shutil.which("zenoh", path=str(BIN)) or shutil.which("zenoh")
    if zenoh_cli is None:
        pytest.skip("zenoh-cli's `zenoh` command is not installed")
    put = subprocess.run(
        [
            zenoh_cli,
            "--mode",
            "client",
            "--connect",
            endpoint,
            "--cfg",
            "scouting/multicast/enabled:false",
            "put",
            "-k",
            "pepper/r7/obs/distance",
            "-v",
            '{"band": "near"}',
        ],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert put.returncode == 0, put.stderr
    out, _ = watch.communicate(timeout=30)
    assert "command" in out and "Call: say 'Come on, here!'" in out
    assert "Speak to" in out and "turn 2" in out


def test_sigterm_stops_the_service_within_a_second(served: tuple[str, subprocess.Popen[str]]) -> None:
    _, proc = served
    start = time.monotonic()
    proc.send_signal(signal.SIGTERM)
    code = proc.wait(timeout=5)
    assert time.monotonic() - start < 1.0
    assert code == 0


def test_sigint_stops_the_service_too(served: tuple[str, subprocess.Popen[str]]) -> None:
    _, proc = served
    proc.send_signal(signal.SIGINT)
    assert proc.wait(timeout=5) == 0


def test_inject_refuses_a_bad_observation_and_a_missing_service() -> None:
    bad = subprocess.run(pepper("inject", "r1", "touch", '{"part": 3}'), capture_output=True, text=True, timeout=30)
    assert bad.returncode == 1 and "$.part" in bad.stderr and "Traceback" not in bad.stderr
    nobody = subprocess.run(
        pepper(
            "inject", "r1", "touch", '{"part": "head"}', "--wait", "0.5", "--connect", f"tcp/127.0.0.1:{free_port()}"
        ),
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert nobody.returncode == 1 and "nobody subscribes" in nobody.stderr


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("[turns]\nwindw = 1\n", "unknown field `windw`"),
        ('model = "/nonexistent.toml"\n', "cannot read the model file"),
        ('[observations.speech.vocabulary]\nhello = "hug"\n', "maps to 'hug'"),
        ('policy = "/nonexistent.json"\n', "cannot read the policy file"),
    ],
)
def test_serve_refuses_a_bad_configuration_in_one_line(tmp_path: Path, text: str, message: str) -> None:
    config = tmp_path / "bad.toml"
    config.write_text(text)
    proc = subprocess.run(
        pepper("serve", "--config", str(config)),
        capture_output=True,
        text=True,
        timeout=60,
        env={**os.environ, "PYTHONWARNINGS": "error"},
    )
    assert proc.returncode == 1
    assert message in proc.stderr and "Traceback" not in proc.stderr


def test_serve_json_logs_are_json_lines(served: tuple[str, subprocess.Popen[str]]) -> None:
    endpoint, proc = served
    subprocess.run(
        pepper("inject", "r9", "speech", '{"text": "hello"}', "--connect", endpoint),
        timeout=30,
        check=True,
        capture_output=True,
    )
    time.sleep(0.5)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=5)
    events = [json.loads(line) for line in err.splitlines() if line.startswith("{")]
    assert any(e["event"] == "serving robot" and e["robot"] == "r9" for e in events)


def test_a_closed_log_reader_does_not_keep_the_service_from_stopping(tmp_path: Path) -> None:
    # `pepper-pomdp serve | head`, or a log collector that died.
    _, proc = start_service(tmp_path)
    try:
        assert proc.stderr is not None and proc.stdout is not None
        proc.stderr.close()
        proc.stdout.close()
        time.sleep(0.3)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=5) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_serve_metrics_listen_serves_prometheus_and_a_bad_address_is_one_line(tmp_path: Path) -> None:
    import urllib.request

    port = free_port()
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    config = tmp_path / "service.toml"
    config.write_text(f'robots = ["r1"]\n[zenoh]\nlisten = ["{endpoint}"]\n[log]\nformat = "json"\n')
    proc = subprocess.Popen(
        pepper("serve", "--config", str(config), "--metrics-listen", f"127.0.0.1:{port}"),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        assert proc.stderr is not None
        for line in proc.stderr:
            if '"service ready"' in line:
                break
        with urllib.request.urlopen(f"http://127.0.0.1:{port}/metrics", timeout=10) as response:
            text = response.read().decode()
        assert 'pepper_pomdp_dropped_total{cause="overflow",robot="r1"} 0.0' in text
        assert "pepper_pomdp_robots 1.0" in text
    finally:
        proc.terminate()
        proc.communicate(timeout=10)
    bad = subprocess.run(
        pepper("serve", "--config", str(config), "--metrics-listen", "nowhere"),
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert bad.returncode != 0
    assert bad.stderr.strip().splitlines()[-1].startswith("pepper-pomdp serve: error: --metrics-listen 'nowhere'")
    assert "Traceback" not in bad.stderr
