"""Child processes for system tests: output collected line by line, the virtual Pepper's journal read back."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

CALL = re.compile(r"\]\s+robot\s+(\w+)\.(\w+)\((.*)\)$")
ENV = {**os.environ, "QI_LOG_LEVEL": "error", "PYTHONUNBUFFERED": "1"}
SCALE = 0.5  # the paper's scenario twice as fast


class Process:
    """A child process whose output lines are collected as they come."""

    def __init__(
        self, args: list[str], *, ready: str, stream: str = "stderr", timeout: float = 60, cwd: str | Path | None = None
    ) -> None:
        self.args = args
        self.lines: list[str] = []
        self._cond = threading.Condition()
        self.proc = subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV, cwd=cwd)
        for pipe in (self.proc.stdout, self.proc.stderr):
            threading.Thread(target=self._read, args=(pipe,), daemon=True).start()
        self.wait_line(lambda line: ready in line, timeout, what=f"{ready!r} from {args[2]}")

    def _read(self, pipe) -> None:
        for line in pipe:
            with self._cond:
                self.lines.append(line.rstrip("\n"))
                self._cond.notify_all()

    def wait_line(self, match: Callable[[str], bool], timeout: float, *, what: str = "a line", start: int = 0) -> str:
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                for line in self.lines[start:]:
                    if match(line):
                        return line
                remaining = deadline - time.monotonic()
                if remaining <= 0 or self.proc.poll() is not None and not remaining > 0:
                    tail = "\n".join(self.lines[-30:])
                    raise AssertionError(f"no {what} within {timeout} s; last lines:\n{tail}")
                self._cond.wait(min(remaining, 0.2))

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGCONT)
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
        self.proc.wait()
        for pipe in (self.proc.stdout, self.proc.stderr):
            if pipe is not None:
                pipe.close()


def robot_calls(pepper: Process, method: str | None = None) -> list[tuple[str, list[object]]]:
    out = []
    for line in list(pepper.lines):
        m = CALL.search(line)
        if m and (method is None or f"{m[1]}.{m[2]}" == method):
            out.append((f"{m[1]}.{m[2]}", json.loads(f"[{m[3]}]")))
    return out


def said(pepper: Process) -> list[str]:
    return [str(args[0]) for name, args in robot_calls(pepper) if name.endswith(".say")]


def serve(*args: str, ready: str = "service ready") -> Process:
    """``pepper-pomdp --log-format json serve ARGS``, once it says ``ready``."""
    return Process([sys.executable, "-m", "pepper_pomdp", "--log-format", "json", "serve", *args], ready=ready)


def virtual_pepper(
    port: int,
    *,
    scenario: str | Path | None = "paper",
    time_scale: float = SCALE,
    start_from: float = 0.0,
    subscriber_fails: bool = False,
) -> Process:
    """A virtual Pepper on ``tcp://127.0.0.1:port`` playing ``scenario`` (None: no user), once it is ready."""
    played = ["--scenario", str(scenario), "--from", str(start_from)] if scenario is not None else []
    extra = ["--subscriber-fails"] if subscriber_fails else []
    return Process(
        [
            sys.executable,
            "-m",
            "pepper_pomdp.bridge_naoqi.virtual",
            "--listen",
            f"tcp://127.0.0.1:{port}",
            *played,
            "--time-scale",
            str(time_scale),
            *extra,
        ],
        ready="ready tcp://",
        timeout=30,
    )


def service_config(path: Path) -> Path:
    """A service configuration whose turn windows fit a user played at ``SCALE``; returns ``path``."""
    from pepper_pomdp.bridge_naoqi.demo import service_config as scaled

    path.write_text(scaled(SCALE), encoding="utf-8")
    return path


def bridge_config(path: Path, qi_port: int, robot: str = "r1") -> Path:
    """A bridge configuration for a virtual Pepper on ``qi_port``, with a quick watchdog and
    reconnection so that the tests of a robot lost or hung run in seconds; returns ``path``."""
    path.write_text(
        f'robot = "{robot}"\nrobot_url = "tcp://127.0.0.1:{qi_port}"\n'
        "[robot_settings]\nwatchdog_period_s = 0.2\nwatchdog_timeout_s = 0.5\nreconnect_max_s = 0.5\n"
        '[log]\nformat = "json"\n',
        encoding="utf-8",
    )
    return path
