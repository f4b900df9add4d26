"""Hearing feedback: Pepper shows at once that it perceived a phrase or a touch.

Pepper's own dialogue shows the person that it heard them: its eyes turn
green while it processes what was said, before it answers ("Interacting
with Pepper", Aldebaran's support pages: "Say a short sentence, in one go.
Pepper takes a little time to process what you said; at this time, his
eyes are green"). ALSpeechRecognition used directly gives no such
feedback ("ALSpeechRecognition", NAOqi 2.8 documentation: "a direct usage
of ALSpeechRecognition does not trigger the Listening feedback"), so the
robot side gives it itself, with ALLeds ("ALLeds API",
http://doc.aldebaran.com/2-5/naoqi/sensors/alleds-api.html):

1. ``ALLeds.fadeRGB(hear_feedback_leds, hear_feedback_colour, hear_feedback_fade_s)``
   (``FaceLeds``, the eyes; green; 0.05 s) as soon as a vocabulary phrase
   above ``speech_min_confidence`` or a touch is perceived;
2. ``hear_feedback_s`` (0.6 s) later, ``ALLeds.reset(hear_feedback_leds)``:
   the group back to its default state. Another perception meanwhile
   keeps the colour on and moves the reset later.

Every call is made with ``_async=True`` from this module's own thread:
``show()`` only queues, so sensing never waits for the LEDs (``fadeRGB``
returns only once the fade is over on a robot). While a command is being
carried out no feedback is given (``hear_feedback_while_acting`` false, the
default): Pepper's dialogue does not listen while it speaks, so it shows
no hearing feedback then; an animation may be using the LEDs; and the
robot answering means the turn such a perception could join has closed.
``hear_feedback = "off"`` switches it all off. A robot without ALLeds (or
whose calls fail) is reported once in the log, never per event.
"""

import logging
import threading
import time

from .compat import Empty, TaskQueue, native
from .session import call_async, error_text, is_connection_error

MYPY = False
if MYPY:  # typing is not in Python 2.7's standard library; mypy reads the type comments
    from typing import Any, Callable, Deque, Dict, List, Optional, Tuple  # noqa: F401  # novm

log = logging.getLogger("bridge_naoqi.robot.feedback")


class HearingFeedback(object):
    """The eye LEDs' answer to what the robot perceived. Thread-safe; ``show`` never blocks."""

    def __init__(self, config, connection, busy=None):
        # type: (Any, Any, Optional[Callable[[], bool]]) -> None
        self.config = config
        self.connection = connection
        self._busy = busy
        self._tasks = TaskQueue(100)
        self._leds = None  # type: Any
        self._warned = False
        self._thread = None  # type: Optional[threading.Thread]
        self.shown = 0  # feedbacks started (for tests and the log)
        self.skipped = 0  # perceptions with no feedback: acting, no ALLeds, or off
        connection.add_listener(self._on_connected, self._on_lost)

    @property
    def enabled(self):
        # type: () -> bool
        return self.config.hear_feedback != "off"

    def start(self):
        # type: () -> None
        if self._thread is None and self.enabled:
            self._thread = threading.Thread(target=self._run, name="naoqi-feedback")
            self._thread.daemon = True
            self._thread.start()

    def close(self):
        # type: () -> None
        try:
            self._tasks.put_nowait(None)
        except Exception:
            pass
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(2.0)

    def show(self, what):
        # type: (str) -> bool
        """``what`` (``"speech"``, ``"touch"``) was perceived: give the feedback; True if it will be."""
        if not self.enabled or self._thread is None or self._leds is None:
            self.skipped += 1
            return False
        if not self.config.hear_feedback_while_acting and self._busy is not None and self._busy():
            self.skipped += 1
            return False
        try:
            self._tasks.put_nowait((what, time.time()))
        except Exception:
            return False  # a burst: the feedback already shows
        return True

    # --- connection listener ----------------------------------------------------

    def _on_connected(self, session):
        # type: (Any) -> None
        if not self.enabled:
            return
        try:
            self._leds = session.service("ALLeds")
        except Exception as exc:
            if is_connection_error(exc):
                raise
            self._leds = None
            log.warning("no hearing feedback: the robot has no ALLeds (%s)", error_text(exc))

    def _on_lost(self, _reason):
        # type: (Any) -> None
        self._leds = None

    # --- the thread ---------------------------------------------------------------

    def _run(self):
        # type: () -> None
        group = native(self.config.hear_feedback_leds)
        lit_until = None  # type: Optional[float]
        while True:
            timeout = None if lit_until is None else max(0.0, lit_until - time.time())
            try:
                task = self._tasks.get(timeout=timeout)
            except Empty:
                task = ()
            if task is None:
                if lit_until is not None:
                    self._call("reset", group)
                return
            if task:
                if lit_until is None:
                    if self._call("fadeRGB", group, int(self.config.hear_feedback_colour),
                                  float(self.config.hear_feedback_fade_s)):
                        self.shown += 1
                        log.debug("hearing feedback for %s", task[0])
                    else:
                        continue
                lit_until = time.time() + float(self.config.hear_feedback_s)
            elif lit_until is not None and time.time() >= lit_until:
                lit_until = None
                self._call("reset", group)

    def _call(self, method, *args):
        # type: (str, *Any) -> bool
        leds = self._leds
        if leds is None:
            return False
        try:
            future = call_async(getattr(leds, method), *args)
            future.addCallback(self._check)
            return True
        except Exception as exc:
            if not self.connection.check_error(exc):
                self._warn(exc)
            return False

    def _check(self, future):
        # type: (Any) -> None
        try:
            if future.hasError():
                error = future.error()
                if not self.connection.check_error(error):
                    self._warn(error)
        except Exception:
            pass

    def _warn(self, error):
        # type: (Any) -> None
        if not self._warned:
            self._warned = True
            log.warning("hearing feedback failed: %s (reported once)", error_text(error))
