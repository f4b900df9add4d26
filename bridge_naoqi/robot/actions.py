"""Acting: carry out action commands with NAOqi calls that never block sensing.

A command is a dict shaped like ``schemas.messages.ActionCommand``
(``id``, ``action``, ``say``, ``animation``, ``posture``, ``timeout``, ...).
``ActionExecutor.execute(command, on_result)`` checks it and queues it for
one worker thread, which runs its stages in order, every call made with
``_async=True`` (a ``qi.Future``):

1. ``ALMotion.wakeUp()`` / ``ALMotion.rest()`` when ``action`` is listed in
   ``motion_actions`` (``wake_up``/``wakeUp`` -> wakeUp, ``rest``/``Rest`` -> rest);
2. ``ALRobotPosture.goToPosture(posture, posture_speed)`` when ``posture`` is set
   (its ``false``, for an unknown posture or an interrupted move, is a failure);
3. together: ``say`` through ``ALAnimatedSpeech.say`` when it holds
   animation markers (``^start(...)``, ``^run(...)``, ...) or
   ``animated_speech`` is on, else ``ALTextToSpeech.say``; and
   ``ALAnimationPlayer.run(animation)`` when ``animation`` is set.

``on_result(id, status, reason)`` gets ``started`` once the first call is
made, then ``done`` or ``failed`` (reason: the NAOqi error text,
"stopped", "preempted by <id>", "timeout after N s", or the connection
error); ``rejected`` (nothing was done) when the robot is not connected or
the command is malformed. A command that comes while another runs
pre-empts it (the running one ends ``failed``, "preempted by <id>").

``stop_current()`` interrupts the running command: its futures are
cancelled, ``ALTextToSpeech.stopAll()`` (which also silences
ALAnimatedSpeech) and, during a posture change, ``ALRobotPosture.stopMove()``
are called. ``go_idle(posture)`` stops and then goes to ``posture``
("Stand"): the safe idle; it reports nothing but the log.
"""

import logging
import re
import threading
import time

from .compat import TaskQueue, native, shorten, string_types, text
from .session import call_async, error_text, future_error

MYPY = False
if MYPY:  # typing is not in Python 2.7's standard library; mypy reads the type comments
    from typing import Any, Callable, Deque, Dict, List, Optional, Tuple  # noqa: F401  # novm

log = logging.getLogger("bridge_naoqi.robot.actions")

_MARKERS = re.compile(r"\^(start|run|wait|stop|mode|call|pCall|startTag|waitTag)\(")
_IDLE_TIMEOUT_S = 30.0
ACTION_SERVICES = ("ALTextToSpeech", "ALAnimatedSpeech", "ALAnimationPlayer", "ALRobotPosture",
                   "ALMotion")


def has_animation_markers(say):
    # type: (Any) -> bool
    return bool(_MARKERS.search(text(say)))


def _show(value):
    # type: (Any) -> str
    if isinstance(value, string_types + (bytes,)):
        return '"%s"' % text(value)
    return repr(value)


def _field(command, name):
    # type: (Dict[str, Any], str) -> Any
    value = command.get(name)
    if value is None:
        return None
    if not isinstance(value, string_types + (bytes,)):
        raise ValueError("`%s` must be a string, got %s" % (name, shorten(repr(value), 60)))
    value = text(value)
    return value if value.strip() else None


class _Run(object):
    """One command being carried out."""

    def __init__(self, command_id, stages, timeout, on_result, idle=False):
        # type: (Any, List[List[Tuple[str, str, Tuple[Any, ...]]]], Optional[float], Optional[Callable[[str, str, str], None]], bool) -> None
        self.id = command_id
        self.stages = stages  # [[(service, method, args), ...], ...]
        self.timeout = timeout
        self.on_result = on_result
        self.idle = idle
        self.futures = []  # type: List[Any]
        self.stage = []  # type: List[Tuple[str, str, Tuple[Any, ...]]]  # of each future
        self.calls = set()  # type: set  # (service, method) being waited for
        self.stop_reason = None
        self.stop_futures = []  # type: List[Any]  # stopAll & co., waited for before the next command starts
        self.robot_stopped = False  # stopAll & co. sent for the current stage
        self.lock = threading.Lock()
        self.wake = threading.Event()


class ActionExecutor(object):
    def __init__(self, config, connection):
        # type: (Any, Any) -> None
        self.config = config
        self.connection = connection
        self._lock = threading.Lock()
        self._proxies = {}  # type: Dict[str, Any]
        self._current = None  # type: Optional[_Run]
        self._pending = []  # type: List[_Run]
        self._tasks = TaskQueue()
        self._closed = False
        self._worker = threading.Thread(target=self._work, name="naoqi-actions")
        self._worker.daemon = True
        self._worker.start()
        connection.add_listener(self._on_connected, self._on_lost)

    # --- public ---------------------------------------------------------------

    def plan(self, command):
        # type: (Dict[str, Any]) -> List[List[Tuple[str, str, Tuple[Any, ...]]]]
        """The stages of ``command`` (raises ValueError when it is malformed)."""
        action = _field(command, "action") or ""
        say = _field(command, "say")
        animation = _field(command, "animation")
        posture = _field(command, "posture")
        stages = []  # type: List[List[Tuple[str, str, Tuple[Any, ...]]]]
        motion = dict(self.config.motion_actions).get(action)
        if motion is not None:
            stages.append([("ALMotion", native(motion), ())])
        if posture:
            stages.append([("ALRobotPosture", "goToPosture",
                            (native(posture), float(self.config.posture_speed)))])
        last = []  # type: List[Tuple[str, str, Tuple[Any, ...]]]
        if say:
            service = ("ALAnimatedSpeech" if self.config.animated_speech or has_animation_markers(say)
                       else "ALTextToSpeech")
            last.append((service, "say", (native(say),)))
        if animation:
            last.append(("ALAnimationPlayer", "run", (native(animation),)))
        if last:
            stages.append(last)
        return stages

    def execute(self, command, on_result):
        # type: (Dict[str, Any], Callable[[str, str, str], None]) -> None
        """Queue ``command``; its fate goes to ``on_result(id, status, reason)``."""
        command_id = command.get("id") if isinstance(command, dict) else None
        if not isinstance(command_id, string_types + (bytes,)) or not text(command_id):
            self._report(on_result, text(command_id or ""), "rejected",
                         "invalid command: no `id`")
            return
        try:
            stages = self.plan(command)
            timeout = command.get("timeout")
            timeout = None if timeout is None else float(timeout)
        except (TypeError, ValueError) as exc:
            self._report(on_result, command_id, "rejected", "invalid command: %s" % shorten(exc))
            return
        if not self.connection.connected:
            self._report(on_result, command_id, "rejected", "robot not connected")
            return
        run = _Run(command_id, stages, timeout, on_result)
        with self._lock:
            closed = self._closed
            if not closed:
                previous = [self._current] + self._pending
                self._pending = [run]
        if closed:
            self._report(on_result, command_id, "rejected", "bridge closed")
            return
        for old in previous:
            if old is not None and not old.idle:
                self._stop(old, "preempted by %s" % text(command_id))
            elif old is not None:
                self._stop(old, "preempted")
        self._tasks.put(run)

    def stop_current(self, reason="stopped"):
        # type: (str) -> bool
        """Interrupt the running (and any queued) command; True if there was one."""
        with self._lock:
            runs = [r for r in [self._current] + self._pending if r is not None]
        for run in runs:
            self._stop(run, reason)
        return bool(runs)

    def go_idle(self, posture="Stand"):
        # type: (str) -> None
        """Stop, then go to ``posture`` (the safe idle). Reported only in the log."""
        self.stop_current("stopped: going idle")
        if not self.connection.connected:
            log.warning("cannot go idle (%s): robot not connected", posture)
            return
        stages = [[("ALRobotPosture", "goToPosture",
                    (native(posture or "Stand"), float(self.config.posture_speed)))]]
        run = _Run("idle", stages, _IDLE_TIMEOUT_S, None, idle=True)
        with self._lock:
            self._pending.append(run)
        self._tasks.put(run)

    @property
    def busy(self):
        # type: () -> bool
        with self._lock:
            return self._current is not None or bool(self._pending)

    def close(self):
        # type: () -> None
        with self._lock:
            self._closed = True
        self.stop_current("bridge closed")
        self._tasks.put(None)
        if self._worker is not threading.current_thread():
            self._worker.join(5.0)

    # --- connection listener ----------------------------------------------------

    def _on_connected(self, session):
        # Fetch every proxy now, on the connection's thread, so that a stop
        # never has to ask a possibly hung robot for one.
        proxies = {}
        for name in ACTION_SERVICES:
            try:
                proxies[name] = session.service(name)
            except Exception as exc:
                if self.connection.check_error(exc):
                    raise
                log.warning("no %s on the robot: %s", name, error_text(exc))
        with self._lock:
            self._proxies = proxies

    def _on_lost(self, reason):
        with self._lock:
            self._proxies = {}
            runs = [r for r in [self._current] + self._pending if r is not None]
        for run in runs:
            self._stop(run, "robot disconnected: %s" % reason, robot=False)

    # --- internals --------------------------------------------------------------

    def _report(self, on_result, command_id, status, reason=""):
        log.info("command %s %s%s", shorten(command_id), status, (": " + shorten(reason, 300)) if reason else "")
        if on_result is None:
            return
        try:
            on_result(command_id, status, reason)
        except Exception:
            log.exception("on_result callback failed")

    def _proxy(self, name):
        with self._lock:
            proxy = self._proxies.get(name)
        if proxy is None:
            proxy = self.connection.service(name)
            with self._lock:
                self._proxies[name] = proxy
        return proxy

    def _stop(self, run, reason, robot=True):
        """Stop ``run``: cancel its futures and (``robot``) tell the robot to stop.

        Under ``run.lock``, like the issuing of its calls: either the worker
        sees the stop before it makes the calls (and makes none), or the stop
        sees the calls' futures (and stops them).
        """
        with run.lock:
            if run.stop_reason is None:
                run.stop_reason = reason
            futures = list(run.futures)
            for future in futures:
                try:
                    future.cancel()
                except Exception:
                    pass
            if robot and futures and not run.robot_stopped and self.connection.connected:
                run.robot_stopped = True
                self._stop_robot(run)
        run.wake.set()

    def _stop_robot(self, run):
        stops = [("ALTextToSpeech", "stopAll", ())]
        if ("ALRobotPosture", "goToPosture") in run.calls:
            stops.append(("ALRobotPosture", "stopMove", ()))
        with self._lock:
            proxies = dict(self._proxies)
        for service, method, args in stops:
            if service not in proxies:
                continue
            try:
                run.stop_futures.append(call_async(getattr(proxies[service], method), *args))
            except Exception as exc:
                log.debug("%s.%s: %s", service, method, error_text(exc))

    def _work(self):
        while True:
            run = self._tasks.get()
            if run is None:
                return
            with self._lock:
                if run in self._pending:
                    self._pending.remove(run)
                self._current = run
            try:
                self._carry_out(run)
            except Exception as exc:
                log.exception("command %s", run.id)
                if not run.idle:
                    self._report(run.on_result, run.id, "failed", error_text(exc))
            finally:
                with self._lock:
                    self._current = None

    def _carry_out(self, run):
        report = (lambda status, reason="": None) if run.idle else (
            lambda status, reason="": self._report(run.on_result, run.id, status, reason))
        if run.stop_reason is not None:
            report("failed", run.stop_reason)
            return
        if not self.connection.connected:
            report("failed", "robot disconnected")
            return
        deadline = None if run.timeout is None else time.time() + run.timeout
        started = False
        if not run.stages:
            report("started")
            report("done")
            return
        for stage in run.stages:
            try:
                calls = [(service, method, getattr(self._proxy(service), method), args)
                         for service, method, args in stage]
                with run.lock:
                    stopped = run.stop_reason
                    if stopped is None:
                        run.calls = {(service, method) for service, method, _m, _a in calls}
                        run.stage = [(service, method, args) for service, method, _m, args in calls]
                        run.robot_stopped = False
                        run.futures = [call_async(bound, *args) for _s, _m, bound, args in calls]
                if stopped is not None:
                    report("failed", stopped)
                    self._settle(run)
                    return
            except Exception as exc:
                self.connection.check_error(exc)
                report("failed", error_text(exc))
                self._settle(run)
                return
            for future in run.futures:
                try:
                    future.addCallback(lambda _f, wake=run.wake: wake.set())
                except Exception:
                    pass  # polled below anyway
            if not started:
                started = True
                report("started")
            error = self._wait_stage(run, deadline)
            if error is not None:
                report("failed", error)
                self._settle(run)
                return
        report("done")

    def _wait_stage(self, run, deadline):
        """``None`` when every future of the stage has its value, else the failure reason."""
        while True:
            run.wake.clear()
            if run.stop_reason is not None:
                return run.stop_reason
            if all(f.isFinished() for f in run.futures):
                for future in run.futures:
                    error = future_error(future)
                    if error is not None:
                        self.connection.check_error(error)
                        return error
                for (service, method, args), future in zip(run.stage, run.futures):
                    if method == "goToPosture" and future.value() is False:
                        # NAOqi's answer to an unknown posture or an interrupted move
                        return "%s.%s(%s) returned false" % (
                            service, method, ", ".join(_show(a) for a in args))
                return None
            for future in run.futures:
                if future.isFinished() and future_error(future) is not None:
                    error = future_error(future)
                    self.connection.check_error(error)
                    self._stop(run, error)
                    return error
            if deadline is not None and time.time() >= deadline:
                reason = "timeout after %.1f s" % run.timeout
                self._stop(run, reason)
                return reason
            run.wake.wait(0.05)

    def _settle(self, run):
        """After a stop, give the stop calls and the stopped calls up to ``stop_grace_s`` to
        end, so that a late ``stopAll`` cannot cut the next command's speech."""
        deadline = time.time() + float(self.config.stop_grace_s)
        with run.lock:  # a stop being made has issued its calls once this is taken
            futures = list(run.stop_futures) + list(run.futures)
        for future in futures:
            remaining = deadline - time.time()
            if remaining <= 0:
                break
            try:
                future.wait(int(remaining * 1000))
            except Exception:
                pass
