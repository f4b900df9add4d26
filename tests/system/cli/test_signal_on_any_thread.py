"""A SIGTERM that the kernel hands to one of zenoh's threads still stops each long-running command.

A signal sent to a process goes to any thread that does not block it: the
main thread usually, but another one when the main thread already has a
signal pending (a SIGCONT just before the SIGTERM, as supervisors and test
harnesses send). Python runs the handler on the main thread only when that
thread is back in the interpreter. ``tgkill`` sends the signal to a thread
of our choosing, so the rare case is made every time.
"""

from __future__ import annotations

import ctypes
import os
import signal
import subprocess
import sys

import pytest

from tests.support.processes import Process
from tests.support.zenoh_router_proc import free_port

pytest.importorskip("zenoh")
pytestmark = pytest.mark.skipif(sys.platform != "linux", reason="tgkill is Linux's")

CLI = [sys.executable, "-m", "pepper_pomdp"]
SYS_TGKILL = {"x86_64": 234, "aarch64": 131}.get(os.uname().machine)


def _tgkill(pid: int, tid: int, signum: int) -> None:
    if SYS_TGKILL is None:
        pytest.skip(f"tgkill's number is not known here ({os.uname().machine})")
    libc = ctypes.CDLL(None, use_errno=True)
    if libc.syscall(SYS_TGKILL, pid, tid, signum) != 0:
        raise OSError(ctypes.get_errno(), "tgkill")


def _stopped_from_another_thread(proc: Process) -> int:
    pid = proc.proc.pid
    others = sorted(int(t) for t in os.listdir(f"/proc/{pid}/task") if int(t) != pid)
    assert others, "the command runs no thread but its main one"
    _tgkill(pid, others[-1], signal.SIGTERM)
    try:
        return proc.proc.wait(10)
    except subprocess.TimeoutExpired:
        proc.stop()
        raise AssertionError(
            f"{proc.args[3]} still ran 10 s after SIGTERM reached a thread other than its main one"
        ) from None


def test_router_stops_when_sigterm_reaches_another_thread() -> None:
    router = Process([*CLI, "router", "--listen", f"tcp/127.0.0.1:{free_port()}"], ready="listening on")
    try:
        assert _stopped_from_another_thread(router) == 0
    finally:
        router.stop()


def test_ros2_adapter_stops_when_sigterm_reaches_another_thread() -> None:
    port = free_port()
    router = Process([*CLI, "router", "--listen", f"tcp/127.0.0.1:{port}"], ready="listening on")
    try:
        adapter = Process(
            [*CLI, "ros2", "--connect", f"tcp/127.0.0.1:{port}", "--no-multicast-scouting"],
            ready="ros2 adapter ready",
        )
        try:
            assert _stopped_from_another_thread(adapter) == 0
        finally:
            adapter.stop()
    finally:
        router.stop()


def test_serve_stops_when_sigterm_reaches_another_thread() -> None:
    served = Process([*CLI, "serve", "--listen", f"tcp/127.0.0.1:{free_port()}"], ready="service ready")
    try:
        assert _stopped_from_another_thread(served) == 0
    finally:
        served.stop()
