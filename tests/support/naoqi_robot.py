"""A small NAOqi robot made of real qi services, and the helpers the robot side's tests share.

``FakeRobot`` is a listening ``qi.Session`` on loopback serving plain Python
services with NAOqi 2.5's names and signatures and faults to inject. Its
ALMemory keeps data apart from events as NAOqi's does ("ALMemory API"):
``insertData`` stores and notifies nobody, ``raiseEvent`` stores and
notifies; ``subscriber_fails`` makes ``subscriber()`` raise ``Invalid
signature`` as qi 3 clients report against NAOqi 2.5.

``python -m tests.support.naoqi_robot --serve URL`` runs a robot with ALMemory
only, until killed (for the watchdog test when the virtual Pepper is absent).
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

REPO = Path(__file__).resolve().parents[2]

# As the robot knows them: bridge_naoqi/ and bridge_naoqi/robot/ copied onto it.
ROBOT_MODULES = sorted(
    "bridge_naoqi.robot" + ("" if p.stem == "__init__" else "." + p.stem)
    for p in (REPO / "bridge_naoqi" / "robot").glob("*.py")
)
FAST = {
    "reconnect_initial_s": 0.05,
    "reconnect_max_s": 0.4,
    "watchdog_period_s": 0.2,
    "watchdog_timeout_s": 0.5,
    "connect_timeout_s": 1.0,
    "stop_grace_s": 0.2,
}
QI_ENV = dict(os.environ, QI_LOG_LEVEL="error")
QI_MISSING = "needs the qi package, whose wheels exist only for Linux x86_64 and CPython 3.10-3.12"


def require_qi() -> Any:
    """The ``qi`` module, or skip the test saying why it cannot run here."""
    import pytest

    return pytest.importorskip("qi", reason=QI_MISSING)


def wait_for(predicate: Any, timeout: float = 5.0, interval: float = 0.01) -> Any:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(interval)
    return predicate()


def free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def python27() -> str | None:
    """A Python 2.7 interpreter (pyenv's 2.7.18, else python2.7 on the PATH), or None."""
    if shutil.which("pyenv"):
        proc = subprocess.run(["pyenv", "prefix", "2.7.18"], capture_output=True, text=True)
        candidate = Path(proc.stdout.strip()) / "bin" / "python"
        if proc.returncode == 0 and candidate.exists():
            return str(candidate)
    return shutil.which("python2.7")


def make_services(journal, grammar_left_behind=False, subscriber_fails=False):
    """Plain Python services with NAOqi 2.5's names and signatures; calls go to ``journal``."""
    import qi

    def note(*call):
        journal.append(call)

    class Subscriber:
        def __init__(self):
            self.signal = qi.Signal()

    @qi.multiThreaded()
    class ALMemory:
        def __init__(self):
            self._subs = {}
            self._data = {}
            self._lock = threading.Lock()

        def subscriber(self, key):
            note("ALMemory.subscriber", key)
            if subscriber_fails:
                raise RuntimeError("Invalid signature")
            with self._lock:
                return self._subs.setdefault(key, Subscriber())

        def raiseEvent(self, key, value):
            with self._lock:
                self._data[key] = value
                sub = self._subs.get(key)
            if sub is not None:
                sub.signal(value)

        def insertData(self, key, value):  # stores; notifies nobody
            with self._lock:
                self._data[key] = value

        def getData(self, key):
            with self._lock:
                if key not in self._data:
                    raise RuntimeError(f'ALMemory::getData\n\tData value "{key}" does not exist')
                return self._data[key]

        def getListData(self, keys):
            note("ALMemory.getListData", list(keys))
            return [self.getData(key) for key in keys]

        def ping(self):
            return True

    @qi.multiThreaded()
    class ALTextToSpeech:
        def __init__(self):
            self.stopped = threading.Event()

        def say(self, text):
            note("ALTextToSpeech.say", text)
            self.stopped.clear()
            if text == "fail":
                raise RuntimeError("ALTextToSpeech::say: speech engine broken")
            if text.startswith("long"):
                self.stopped.wait(10)

        def stopAll(self):
            note("ALTextToSpeech.stopAll")
            self.stopped.set()

    @qi.multiThreaded()
    class ALAnimatedSpeech:
        def say(self, text):
            note("ALAnimatedSpeech.say", text)

    @qi.multiThreaded()
    class ALAnimationPlayer:
        def run(self, name):
            note("ALAnimationPlayer.run", name)
            if "missing" in name:
                raise RuntimeError(f"ALAnimationPlayer::run: Animation not found: {name}")
            time.sleep(0.05)

    @qi.multiThreaded()
    class ALRobotPosture:
        def goToPosture(self, name, speed):
            note("ALRobotPosture.goToPosture", name, speed)
            return name in ("Stand", "StandInit", "StandZero", "Crouch")  # NAOqi: false if unknown

        def stopMove(self):
            note("ALRobotPosture.stopMove")

    @qi.multiThreaded()
    class ALMotion:
        def wakeUp(self):
            note("ALMotion.wakeUp")

        def rest(self):
            note("ALMotion.rest")

    class ALSpeechRecognition:
        def __init__(self):
            self.grammar_left_behind = grammar_left_behind

        def pause(self, flag):
            note("ALSpeechRecognition.pause", flag)

        def setLanguage(self, language):
            note("ALSpeechRecognition.setLanguage", language)

        def setVocabulary(self, words, spotting):
            note("ALSpeechRecognition.setVocabulary", list(words), spotting)
            if self.grammar_left_behind:
                raise RuntimeError(
                    'ALSpeechRecognition::setVocabulary: a grammar named "modifiable_grammar" already exists.'
                )

        def subscribe(self, name):
            note("ALSpeechRecognition.subscribe", name)

        def unsubscribe(self, name):
            note("ALSpeechRecognition.unsubscribe", name)
            self.grammar_left_behind = False

        def removeAllContext(self):
            note("ALSpeechRecognition.removeAllContext")

    def extractor(name):
        class Extractor:
            def subscribe(self, subscriber):
                note(name + ".subscribe", subscriber)

            def unsubscribe(self, subscriber):
                note(name + ".unsubscribe", subscriber)

        return Extractor()

    services = {
        "ALMemory": ALMemory(),
        "ALTextToSpeech": ALTextToSpeech(),
        "ALAnimatedSpeech": ALAnimatedSpeech(),
        "ALAnimationPlayer": ALAnimationPlayer(),
        "ALRobotPosture": ALRobotPosture(),
        "ALMotion": ALMotion(),
        "ALSpeechRecognition": ALSpeechRecognition(),
    }
    for name in ("ALPeoplePerception", "ALFaceCharacteristics", "ALSonar"):
        services[name] = extractor(name)
    return services


class FakeRobot:
    """A listening qi session on 127.0.0.1 serving ``make_services``; can stop and restart."""

    def __init__(self, port=None, **options):
        self.port = port or free_port()
        self.url = f"tcp://127.0.0.1:{self.port}"
        self.options = options
        self.journal = []
        self.session = None
        self.services = {}
        self._ids = []

    def start(self):
        import qi

        self.services = make_services(self.journal, **self.options)
        self.session = qi.Session()
        self.session.listenStandalone(self.url)
        self._ids = [self.session.registerService(name, service) for name, service in self.services.items()]
        return self

    def stop(self):
        """As the virtual Pepper stops: the services are unregistered before the session closes,
        and calls still blocked (a long ``say``, which the client sees fail as the session goes)
        are released at once, not left running into the next session: libqi can crash the
        process when a listening session closes under calls in flight and another one starts."""
        if self.session is not None:
            for service_id in reversed(self._ids):
                try:
                    self.session.unregisterService(service_id)
                except RuntimeError:
                    pass
            self.session.close()
            self.session = None
            self._ids = []
            for service in self.services.values():
                stopped = getattr(service, "stopped", None)
                if stopped is not None:
                    stopped.set()

    def raise_event(self, key, value):
        self.services["ALMemory"].raiseEvent(key, value)

    def insert_data(self, key, value):
        self.services["ALMemory"].insertData(key, value)

    def calls(self, name):
        return [call[1:] for call in list(self.journal) if call[0] == name]


class Recorder:
    """The three link callbacks, recording what they get."""

    def __init__(self):
        self.observations = []
        self.results = []
        self.states = []

    def on_observation(self, obs):
        self.observations.append(obs)

    def on_result(self, command_id, status, reason):
        self.results.append((command_id, status, reason))

    def on_state(self, state, reason):
        self.states.append((state, reason))

    def of(self, modality):
        return [o["payload"] for o in list(self.observations) if o["modality"] == modality]

    def statuses(self, command_id):
        return [r[1] for r in list(self.results) if r[0] == command_id]

    def result(self, command_id, status):
        return wait_for(lambda: next((r for r in list(self.results) if r[0] == command_id and r[1] == status), None))


def start_link(url, **settings):
    from pepper_pomdp.bridge_naoqi.robot.link import NaoqiLink

    recorder = Recorder()
    config = dict(FAST, url=url)
    config.update(settings)
    link = NaoqiLink(**config)
    link.start(recorder.on_observation, recorder.on_result, recorder.on_state)
    if not link.wait_state("connected", 5.0):
        link.close()
        raise AssertionError(f"the link did not connect to {url}: {recorder.states}")
    return link, recorder


def command(command_id, **fields):
    base = {"id": command_id, "robot": "r1", "turn": 1, "stratum": "dialogue", "action": "Greet"}
    base.update(fields)
    return base


# --- against a real qi session ------------------------------------------------------


def serve_minimal(url):
    """Run as ``--serve URL``: a robot with ALMemory only, until killed."""
    import qi

    services = make_services([])
    session = qi.Session()
    session.listenStandalone(url)
    session.registerService("ALMemory", services["ALMemory"])
    sys.stdout.write("ready\n")
    sys.stdout.flush()
    while True:
        time.sleep(1)


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "--serve":
        serve_minimal(sys.argv[2])
