"""The robot link: the one small interface the bus side uses to reach a robot.

``RobotLink`` is what the bus side programs against; two implementations:

- ``NaoqiLink(config)`` (here): in-process, talks qi to NAOqi directly
  (Python 3 on a companion PC, or Python 2.7 on the robot);
- ``lineproto.LineProtoLink(host, port)``: a client of
  ``python -m bridge_naoqi.robot --listen HOST:PORT`` running elsewhere
  (typically on the robot's own Python 2.7), over JSON lines.

Callbacks (all may run on the link's own threads, never the caller's):

- ``on_observation(obs)``: ``obs = {"modality": "distance"|"emotion"|"touch"|"speech",
  "payload": {... "stamp": unix_s, "seq": n}}``, in ``seq`` order;
- ``on_result(id, status, reason)``: ``status`` is started, done, failed or rejected;
- ``on_state(state, reason)``: ``state`` is "connected" or "disconnected";
- ``on_asr(status)``: ``status = {"state": "listening"|"deaf"|"unknown",
  "reason": "...", "words": n}``, the robot's speech recognition, once at
  start and on every change (see ``recognition``): deaf when the vocabulary
  is empty, when ALSpeechRecognition refuses it or cannot be subscribed, or
  while ALDialog (Autonomous Life's dialogue) holds the recogniser; unknown
  while the robot is not connected.

``set_vocabulary(words)`` may be called at any time, before or after
``start``: the phrases ALSpeechRecognition listens for, applied at once
when connected and again on every reconnection.
"""

import logging
import threading
import time

from .actions import ActionExecutor
from .config import RobotConfig, check_vocabulary
from .feedback import HearingFeedback
from .obsqueue import ObservationQueue
from .sensing import Sensing
from .session import Connection

MYPY = False
if MYPY:  # typing is not in Python 2.7's standard library; mypy reads the type comments
    from typing import Any, Callable, Deque, Dict, List, Optional, Tuple  # noqa: F401  # novm

log = logging.getLogger("bridge_naoqi.robot.link")


class RobotLink(object):
    """Abstract: how the bus side talks to one robot."""

    def start(self, on_observation, on_result=None, on_state=None, on_asr=None):
        # type: (Callable[[Dict[str, Any]], None], Optional[Callable[[str, str, str], None]], Optional[Callable[[str, str], None]], Optional[Callable[[Dict[str, Any]], None]]) -> RobotLink
        """Connect (in the background) and start delivering; returns immediately."""
        raise NotImplementedError

    def set_vocabulary(self, words):
        # type: (List[str]) -> None
        """The phrases to listen for (a list of strings); any time, before or after ``start``.

        Raises ValueError for anything but a list of strings.
        """
        raise NotImplementedError

    def execute(self, command):
        # type: (Dict[str, Any]) -> None
        """Carry out one ``ActionCommand``-shaped dict; its fate goes to ``on_result``."""
        raise NotImplementedError

    def stop_current(self):
        # type: () -> None
        """Interrupt the running action (the result is ``failed``, "stopped")."""
        raise NotImplementedError

    def go_idle(self, posture="Stand"):
        # type: (str) -> None
        """Stop whatever runs and go to ``posture``: the safe idle."""
        raise NotImplementedError

    def close(self):
        # type: () -> None
        """Stop everything; no callback is called after this returns."""
        raise NotImplementedError

    @property
    def connected(self):
        # type: () -> bool
        raise NotImplementedError

    def __enter__(self):
        # type: () -> RobotLink
        return self

    def __exit__(self, *exc_info):
        # type: (*Any) -> None
        self.close()


class NaoqiLink(RobotLink):
    """In-process robot link over a qi session.

    ``NaoqiLink(config=None, **settings)``: a ``RobotConfig`` or its settings
    as keywords (``url=...``, ``vocabulary=[...]``, ...).
    """

    def __init__(self, config=None, **settings):
        # type: (Optional[RobotConfig], **Any) -> None
        if config is None:
            config = RobotConfig(**settings)
        elif settings:
            config = RobotConfig(**dict(config.as_dict(), **settings))
        self.config = config
        self.queue = ObservationQueue(config.queue_size)
        self._on_observation = None  # type: Optional[Callable[[Dict[str, Any]], None]]
        self._on_result = None  # type: Optional[Callable[[str, str, str], None]]
        self._on_state = None  # type: Optional[Callable[[str, str], None]]
        self._state_cond = threading.Condition()
        self._state = None  # type: Optional[str]
        self._closed = threading.Event()
        self._on_asr = None  # type: Optional[Callable[[Dict[str, Any]], None]]
        self.connection = Connection(config, on_state=self._state_changed)
        self.actions = ActionExecutor(config, self.connection)
        self.feedback = HearingFeedback(config, self.connection, busy=lambda: self.actions.busy)
        self.sensing = Sensing(config, self.queue, self.connection, self.feedback)
        self._dispatcher = None  # type: Optional[threading.Thread]

    # --- RobotLink ----------------------------------------------------------------

    def start(self, on_observation, on_result=None, on_state=None, on_asr=None):
        # type: (Callable[[Dict[str, Any]], None], Optional[Callable[[str, str, str], None]], Optional[Callable[[str, str], None]], Optional[Callable[[Dict[str, Any]], None]]) -> RobotLink
        self._on_observation = on_observation
        self._on_result = on_result
        self._on_state = on_state
        self._on_asr = on_asr
        self._dispatcher = threading.Thread(target=self._dispatch, name="naoqi-observations")
        self._dispatcher.daemon = True
        self._dispatcher.start()
        self.sensing.recognition.set_on_status(self._asr_changed)
        self.feedback.start()
        self.sensing.start()
        self.connection.start()
        return self

    def set_vocabulary(self, words):
        # type: (List[str]) -> None
        words = check_vocabulary(words, allow_text=False)
        self.config.vocabulary = words
        self.sensing.recognition.set_vocabulary(words)

    @property
    def asr(self):
        # type: () -> Dict[str, Any]
        """The speech recognition's status, as ``on_asr`` last got it."""
        return self.sensing.recognition.status

    def execute(self, command):
        # type: (Dict[str, Any]) -> None
        self.actions.execute(command, self._result)

    def stop_current(self):
        # type: () -> None
        self.actions.stop_current()

    def go_idle(self, posture="Stand"):
        # type: (str) -> None
        self.actions.go_idle(posture)

    def close(self):
        # type: () -> None
        if self._closed.is_set():
            return
        self.sensing.close()
        self.feedback.close()
        self.actions.close()
        self._closed.set()
        self.connection.close()
        self.queue.close()
        if self._dispatcher is not None:
            self._dispatcher.join(2.0)

    @property
    def connected(self):
        # type: () -> bool
        return self.connection.connected

    @property
    def state(self):
        # type: () -> Optional[str]
        return self._state

    def wait_state(self, state, timeout=10.0):
        # type: (str, float) -> bool
        """Block until the link's state is ``state``; True if it was in time."""
        deadline = time.time() + timeout
        with self._state_cond:
            while self._state != state:
                remaining = deadline - time.time()
                if remaining <= 0:
                    return False
                self._state_cond.wait(min(remaining, 0.1))
            return True

    # --- internals ----------------------------------------------------------------

    def _state_changed(self, state, reason):
        # type: (str, str) -> None
        with self._state_cond:
            self._state = state
            self._state_cond.notify_all()
        if self._on_state is not None and not self._closed.is_set():
            try:
                self._on_state(state, reason)
            except Exception:
                log.exception("on_state callback failed")

    def _asr_changed(self, status):
        # type: (Dict[str, Any]) -> None
        if self._on_asr is not None and not self._closed.is_set():
            try:
                self._on_asr(status)
            except Exception:
                log.exception("on_asr callback failed")

    def _result(self, command_id, status, reason):
        # type: (str, str, str) -> None
        if self._on_result is not None:
            try:
                self._on_result(command_id, status, reason)
            except Exception:
                log.exception("on_result callback failed")

    def _dispatch(self):
        # type: () -> None
        while not self._closed.is_set():
            obs = self.queue.get()
            if obs is None or self._closed.is_set():
                break
            if self._on_observation is None:
                continue
            try:
                self._on_observation(obs)
            except Exception:
                log.exception("on_observation callback failed")
