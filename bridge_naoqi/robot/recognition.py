"""Speech recognition: give ALSpeechRecognition the vocabulary, keep it listening, say when it is deaf.

``Recognition(config, connection, on_status)`` owns the vocabulary (the
``vocabulary`` setting, then whatever ``set_vocabulary(words)`` gives, at
any time) and the robot's recogniser ("ALSpeechRecognition API",
http://doc.aldebaran.com/2-5/naoqi/audio/alspeechrecognition-api.html).
On every (re)connection, on every change of vocabulary and every
``asr_check_s`` (2 s) it

1. reads ``ALSpeechRecognition.getSubscribersInfo()`` ("ALExtractor API");
   a subscriber named like ``ALDialog`` means Pepper's dialogue engine holds
   the recogniser: ALSpeechRecognition "is a low level module [...] fully
   integrated in ALDialog" (NAOqi 2.8 documentation), whose topics then
   decide what is recognised, as when Autonomous Life's dialogue runs
   ("Interacting with Pepper": with Autonomous Life on, Pepper listens
   for a few words even before it has seen anybody). The bridge leaves it
   alone and is **deaf** until it goes (e.g. ``ALAutonomousLife.setState("disabled")``);
2. when the vocabulary is not yet the robot's, or the bridge's subscription
   is gone: ``pause(True)``, ``setLanguage`` (``asr_language``, if set),
   ``setVocabulary(words, word_spotting)``, ``pause(False)``, then
   ``subscribe(subscriber_name)`` if not subscribed. A failure (on NAOqi 2.5
   ``A grammar named "modifiable_grammar" already exists``, left by an
   unclean exit or held by another module; ``setVocabulary`` refused while
   the engine runs; ``subscribe`` refused) is met once by ``unsubscribe``
   and ``removeAllContext`` and the sequence again; a second failure is
   **deaf**, with NAOqi's error as the reason (and the engine un-paused,
   so that another user of it is not left deaf too).

``on_status(status)`` gets ``{"state": "listening"|"deaf"|"unknown",
"reason": "...", "words": n}`` at start and on every change (``words``:
the phrases of the vocabulary). Deaf also when the vocabulary is empty
(nothing is subscribed then); unknown while the robot is not connected.
Each change to deaf is logged once, as a warning. The robot calls run on
the connection's thread (at connect) or this module's thread, never on
the caller's: ``set_vocabulary`` only records the words.
"""

import logging
import threading
import time

from .compat import Empty, TaskQueue, native, text
from .config import check_vocabulary
from .session import error_text, is_connection_error

MYPY = False
if MYPY:  # typing is not in Python 2.7's standard library; mypy reads the type comments
    from typing import Any, Callable, Deque, Dict, List, Optional, Tuple  # noqa: F401  # novm

log = logging.getLogger("bridge_naoqi.robot.recognition")

LISTENING, DEAF, UNKNOWN = "listening", "deaf", "unknown"
NO_VOCABULARY = "no vocabulary: ALSpeechRecognition has no phrase to listen for"
_RETRY_PENDING_S = 0.2


class _Refused(Exception):
    """A step of the set-up that NAOqi refused (its text says which)."""


def holders(names, ours):
    # type: (List[Any], Any) -> List[Any]
    """The subscribers of ALSpeechRecognition, other than ``ours``, that take it over (ALDialog)."""
    return [n for n in names if n != ours and "dialog" in text(n).lower()]


class Recognition(object):
    """The vocabulary and the state of ALSpeechRecognition for one robot link. Thread-safe."""

    def __init__(self, config, connection, on_status=None):
        # type: (Any, Any, Optional[Callable[[Dict[str, Any]], None]]) -> None
        self.config = config
        self.connection = connection
        self._on_status = on_status
        self._lock = threading.Lock()
        self._report_lock = threading.Lock()
        self._robot_lock = threading.RLock()
        self._words = list(config.vocabulary)  # type: List[Any]
        self._status = None  # type: Optional[Dict[str, Any]]
        self._tasks = TaskQueue()
        self._thread = None  # type: Optional[threading.Thread]
        self._closed = threading.Event()
        self._forget()
        if self._words:
            self._report(UNKNOWN, "not connected to the robot yet")
        else:
            self._report(DEAF, NO_VOCABULARY)

    def _forget(self):
        # type: () -> None
        self._asr = None  # type: Any
        self._applied = None  # type: Optional[List[Any]]  # the vocabulary the robot has from us
        self._subscribed = False

    # --- public ---------------------------------------------------------------

    @property
    def status(self):
        # type: () -> Dict[str, Any]
        with self._lock:
            return dict(self._status or {})

    @property
    def words(self):
        # type: () -> List[Any]
        with self._lock:
            return list(self._words)

    @property
    def module(self):
        # type: () -> Any
        """The ALSpeechRecognition proxy while subscribed (to unsubscribe at close), else None."""
        return self._asr if self._subscribed else None

    def set_on_status(self, on_status):
        # type: (Optional[Callable[[Dict[str, Any]], None]]) -> None
        """Report to ``on_status`` from now on, starting with the current status."""
        with self._report_lock:
            self._on_status = on_status
            self._call(self.status)

    def set_vocabulary(self, words):
        # type: (Any) -> None
        """Listen for ``words`` from now on (applied at once when connected, and on every reconnection)."""
        words = check_vocabulary(words, allow_text=False)
        with self._lock:
            if words == self._words:
                return
            self._words = words
        log.info("vocabulary: %d phrase(s)", len(words))
        if not words:
            self._report(DEAF, NO_VOCABULARY)
        elif not self.connection.connected:
            self._report(UNKNOWN, "not connected to the robot yet")
        self._tasks.put("refresh")

    def start(self):
        # type: () -> None
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="naoqi-recognition")
            self._thread.daemon = True
            self._thread.start()

    def close(self):
        # type: () -> None
        self._closed.set()
        self._tasks.put(None)
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(5.0)

    # --- from Sensing's connection listener ---------------------------------------------

    def on_connected(self, session):
        # type: (Any) -> None
        with self._robot_lock:
            self._forget()
            try:
                self._asr = session.service("ALSpeechRecognition")
            except Exception as exc:
                if is_connection_error(exc):
                    raise
                self._report(DEAF, "the robot has no ALSpeechRecognition: %s" % error_text(exc))
                return
            self._refresh()

    def on_lost(self, reason):
        # type: (Any) -> None
        with self._robot_lock:
            self._forget()
        if self.words:
            self._report(UNKNOWN, "robot disconnected: %s" % text(reason))

    # --- internals --------------------------------------------------------------

    def _run(self):
        # type: () -> None
        period = float(self.config.asr_check_s)
        next_check = time.time() + period if period > 0 else None
        pending = False  # a change came while not connected: apply it once connected
        while True:
            deadlines = [] if next_check is None else [next_check]
            if pending:
                deadlines.append(time.time() + _RETRY_PENDING_S)
            timeout = max(0.01, min(deadlines) - time.time()) if deadlines else None
            try:
                task = self._tasks.get(timeout=timeout)
            except Empty:
                task = "check"
            if task is None or self._closed.is_set():
                return
            if next_check is not None and time.time() >= next_check:
                next_check = time.time() + period
            if not self.connection.connected:
                pending = pending or task == "refresh"
                continue
            pending = False
            try:
                with self._robot_lock:
                    if self._asr is not None:
                        self._refresh()
            except Exception as exc:
                if not self.connection.check_error(exc):
                    log.warning("checking speech recognition failed: %s", error_text(exc))

    def _refresh(self):
        # type: () -> None
        """Check who holds the recogniser, (re)apply the vocabulary if needed, report. Under _robot_lock."""
        asr = self._asr
        words = self.words
        name = native(self.config.subscriber_name)
        if not words:
            if self._subscribed:
                self._subscribed = False
                self._quietly(asr, "unsubscribe", name)
            self._applied = None
            self._report(DEAF, NO_VOCABULARY)
            return
        names = self._subscribers(asr)
        taken = holders(names or [], text(name))
        if taken:
            self._report(DEAF, "%s holds ALSpeechRecognition%s: its topics, not this vocabulary, are "
                         "listened for; stop it (e.g. ALAutonomousLife.setState(\"disabled\"))"
                         % (", ".join(text(n) for n in taken), self._life_state()))
            return
        if names is not None and text(name) not in [text(n) for n in names]:
            self._subscribed = False  # unsubscribed behind our back (or by a NAOqi restart of the module)
        if self._applied != words or not self._subscribed:
            error = self._apply(asr, words, name)
            if error is not None:
                self._report(DEAF, error)
                return
        self._report(LISTENING, "%d phrase(s), word spotting %s"
                     % (len(words), "on" if self.config.word_spotting else "off"))

    def _apply(self, asr, words, name):
        # type: (Any, List[Any], Any) -> Optional[str]
        """Set the vocabulary and subscribe; ``None`` when done, else why not."""
        for attempt in (1, 2):
            try:
                self._step(asr, "pause", True)
                if self.config.asr_language:
                    self._step(asr, "setLanguage", native(self.config.asr_language))
                self._step(asr, "setVocabulary", [native(w) for w in words],
                           bool(self.config.word_spotting))
                self._step(asr, "pause", False)
                if not self._subscribed:
                    self._step(asr, "subscribe", name)
                    self._subscribed = True
                self._applied = list(words)
                log.info("speech recognition on: %d phrase(s), word spotting %s",
                         len(words), bool(self.config.word_spotting))
                return None
            except _Refused as exc:
                reason = text(exc.args[0])
            if attempt == 1:
                log.warning("setting up speech recognition failed (%s); unsubscribing %r and "
                            "retrying once", reason, name)
                self._subscribed = False
                self._quietly(asr, "unsubscribe", name)
                self._quietly(asr, "removeAllContext")
        self._quietly(asr, "pause", False)  # do not leave the engine paused for its other users
        if "grammar" in reason.lower():
            reason += " (a grammar of another module, such as ALDialog's, is loaded)"
        return reason

    def _step(self, asr, method, *args):
        # type: (Any, str, *Any) -> None
        try:
            getattr(asr, method)(*args)
        except Exception as exc:
            if is_connection_error(exc):
                raise
            raise _Refused("ALSpeechRecognition.%s refused: %s" % (method, error_text(exc)))

    def _quietly(self, asr, method, *args):
        # type: (Any, str, *Any) -> None
        try:
            getattr(asr, method)(*args)
        except Exception as exc:
            if is_connection_error(exc):
                raise
            log.debug("ALSpeechRecognition.%s: %s", method, error_text(exc))

    def _subscribers(self, asr):
        # type: (Any) -> Optional[List[Any]]
        """The names subscribed to ALSpeechRecognition, or None when the robot does not say."""
        try:
            info = asr.getSubscribersInfo()
        except Exception as exc:
            if is_connection_error(exc):
                raise
            return None
        names = []
        for row in info or []:
            if isinstance(row, (list, tuple)) and row:
                names.append(text(row[0]))
            elif row:
                names.append(text(row))
        return names

    def _life_state(self):
        # type: () -> str
        try:
            state = self.connection.service("ALAutonomousLife").getState()
        except Exception as exc:
            if is_connection_error(exc):
                raise
            return ""
        return " (Autonomous Life: %s)" % text(state)

    def _report(self, state, reason):
        # type: (str, str) -> None
        with self._report_lock:
            status = {"state": state, "reason": text(reason), "words": len(self.words)}
            with self._lock:
                if status == self._status:
                    return
                self._status = status
            if state == DEAF:
                log.warning("speech recognition is deaf: %s", reason)
            self._call(status)

    def _call(self, status):
        # type: (Dict[str, Any]) -> None
        if self._on_status is None or not status:
            return
        try:
            self._on_status(dict(status))
        except Exception:
            log.exception("on_asr callback failed")
