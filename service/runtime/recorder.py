"""The recorder: every key of one robot (or of all) from zenoh into MCAP files.

Samples are queued by zenoh itself (a ring channel, in Rust): no Python
runs on the bus's threads when a message arrives, so recording takes
nothing from the service at the moment it decides. One writer thread of
the recorder's own empties the channel every ``batch_every`` seconds and
converts, encodes and writes the batch. A backlog beyond ``capacity``
(a disk far too slow) loses the oldest messages. Liveliness changes are
few and come through a callback.

Times: a message's ``log_time`` is its bus time, zenoh's timestamp (the
writer's clock when a sample has none); its ``publish_time`` is the
sender's ``stamp`` from the payload, or the bus time when it has none.

Health: the recorder puts a ``RecorderHealth`` on ``pepper/@recorder/{zenoh id}``
(a verbatim chunk, so no ``pepper/*/**`` subscriber, itself included,
records it) whenever its counts changed, at most once a second, and a last
one when it stops. After a write fails (a full disk) nothing more is
written: every message that comes after is counted as lost, there and in
its last log line.
"""

from __future__ import annotations

import json
import threading
import time
from collections import deque

import msgspec
import structlog
import zenoh

from pepper_pomdp.errors import ConfigError
from pepper_pomdp.runtime.recording import Entry, RecordingWriter
from pepper_pomdp.runtime.zenoh_config import check_credential_files
from pepper_pomdp.schemas import Liveliness, encode, keys

__all__ = ["HEALTH_PREFIX", "BackgroundRecorder", "Recorder", "RecorderHealth", "service_recorder_config"]

log = structlog.get_logger("pepper_pomdp.recorder")

#: Where recorders report: ``pepper/@recorder/{zenoh id}``.
HEALTH_PREFIX = f"{keys.PREFIX}/@recorder"
#: Seconds between two health reports (when something changed).
HEALTH_INTERVAL = 1.0


class RecorderHealth(msgspec.Struct, kw_only=True):
    """What a recorder wrote and lost since it started."""

    recording: bool  # False once a write failed, or once it stopped
    written: int
    lost: int  # messages that came after a failed write, never written
    error: str | None
    files: list[str]
    stamp: float


class _Stamped(msgspec.Struct):
    """The one field of any payload the recorder looks at."""

    stamp: float | None = None


_stamp_of = msgspec.json.Decoder(_Stamped)


def _sender_stamp(payload: bytes) -> float | None:
    try:
        return _stamp_of.decode(payload).stamp
    except msgspec.DecodeError:
        return None


def _entry(sample: zenoh.Sample, now: float) -> Entry:
    ts = sample.timestamp
    bus_time = now if ts is None else ts.get_time_as_ntp64().as_secs_f64()
    payload = sample.payload.to_bytes()
    stamp = _sender_stamp(payload)
    return Entry(bus_time, bus_time if stamp is None else stamp, str(sample.key_expr), payload)


class Recorder:
    """Subscribes on ``session`` to ``pepper/{robot}/**`` and the liveliness tokens, and writes them."""

    def __init__(
        self,
        session: zenoh.Session,
        writer: RecordingWriter,
        *,
        robot: str = "*",
        capacity: int = 100_000,
        batch_every: float = 0.05,
        owns_session: bool = False,
    ) -> None:
        if robot != "*":
            keys.check_robot_id(robot)
        self.session = session
        self.owns_session = owns_session
        self.writer = writer
        self.robot = robot
        self.error: BaseException | None = None
        #: Messages received after a write failed, and so never written.
        self.lost = 0
        self.capacity = capacity
        self._reported: tuple[int, int, bool] | None = None
        self._reported_at = 0.0
        self.batch_every = batch_every
        self._alive: deque[Entry] = deque()
        self._samples: zenoh.Subscriber[zenoh.handlers.Handler[zenoh.Sample]] | None = None
        self._declared: list[zenoh.Subscriber] = []
        self._stopping = threading.Event()
        self._thread = threading.Thread(target=self._write_loop, name="recorder", daemon=True)

    def start(self) -> None:
        if self._thread.is_alive():
            return
        alive_changes, clock = self._alive, time.time

        def on_alive(sample: zenoh.Sample) -> None:
            alive = encode(Liveliness(alive=sample.kind == zenoh.SampleKind.PUT))
            now = clock()
            alive_changes.append(Entry(now, now, str(sample.key_expr), alive))

        self._samples = self.session.declare_subscriber(
            f"{keys.PREFIX}/{self.robot}/**", zenoh.handlers.RingChannel(self.capacity)
        )
        self._declared.append(self._samples)
        self._declared.append(
            self.session.liveliness().declare_subscriber(keys.alive(self.robot, "*"), on_alive, history=True)
        )
        self._thread.start()
        log.info("recording", robot=self.robot, directory=str(self.writer.directory))

    def _write_loop(self) -> None:
        while not self._stopping.wait(self.batch_every):
            self._drain()
            self._tick()
        self._drain()

    def _drain(self) -> None:
        batch: list[Entry] = []
        now = time.time()
        while self._alive:
            batch.append(self._alive.popleft())
        if self._samples is not None:
            while (sample := self._samples.try_recv()) is not None:
                batch.append(_entry(sample, now))
        batch.sort(key=lambda e: e.log_time)
        for entry in batch:
            if self.error is not None:
                self.lost += 1  # dropped and counted: memory stays bounded, the bus never waits for the disk
                continue
            try:
                self.writer.write(entry)
            except Exception as exc:  # a full disk: said once
                self.error = exc
                self.lost += 1
                log.error("recording failed; messages are no longer written", error=str(exc))

    def _tick(self) -> None:
        try:
            self.writer.tick()
        except Exception as exc:
            if self.error is None:
                self.error = exc
                log.error("recording failed; messages are no longer written", error=str(exc))
        self._report()

    def health(self, *, recording: bool | None = None) -> RecorderHealth:
        return RecorderHealth(
            recording=self.error is None if recording is None else recording,
            written=self.writer.messages,
            lost=self.lost,
            error=None if self.error is None else str(self.error),
            files=[str(p) for p in self.writer.files],
            stamp=time.time(),
        )

    def _report(self, *, final: bool = False) -> None:
        """Put the health on the recorder's key when it changed (at most once a second), or ``final``ly."""
        state = (self.writer.messages, self.lost, self.error is None and not final)
        now = time.monotonic()
        if not final and (state == self._reported or now - self._reported_at < HEALTH_INTERVAL):
            return
        self._reported, self._reported_at = state, now
        try:
            self.session.put(
                f"{HEALTH_PREFIX}/{self.session.zid()}", msgspec.json.encode(self.health(recording=state[2]))
            )
        except Exception:  # the session is closing: the log line says it all
            pass

    def stop(self) -> None:
        """Write what has come, stop listening, close the file (with its summary)."""
        if self._thread.is_alive():
            self._stopping.set()
            self._thread.join()  # its last batch empties the channel
        for item in self._declared:
            try:
                item.undeclare()
            except Exception:  # the session is already closing
                pass
        self._declared.clear()
        self._samples = None
        try:
            self.writer.close()
        except Exception as exc:  # a full disk: the file ends without its summary, read up to its last flush
            if self.error is None:
                self.error = exc
            log.error("recording not closed cleanly", error=str(exc))
        finally:
            self._report(final=True)
            if self.owns_session and not self.session.is_closed():
                self.session.close()
        files = [str(p) for p in self.writer.files]
        if self.error is not None:
            log.error(
                "recording stopped after a failed write",
                messages=self.writer.messages,
                lost=self.lost,
                error=str(self.error),
                files=files,
            )
        else:
            log.info("recording stopped", messages=self.writer.messages, lost=self.lost, files=files)

    @classmethod
    def open(cls, config: zenoh.Config, writer: RecordingWriter, *, robot: str = "*") -> Recorder:
        """A recorder on a zenoh session of its own (closed when it stops), started."""
        try:
            check_credential_files(config)
            session = zenoh.open(config)
        except ConfigError:
            writer.close()
            raise
        except Exception as exc:
            writer.close()
            raise ConfigError(
                f"cannot open the recorder's zenoh session: {exc} "
                "(is the service, or the router, running and reachable with these zenoh settings?)"
            ) from None
        recorder = cls(session, writer, robot=robot, owns_session=True)
        recorder.start()
        return recorder

    def __enter__(self) -> Recorder:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


#: A client that waits for the service: connects whenever it comes up, retrying quickly.
_WAITING_CLIENT = {
    "mode": '"client"',
    "scouting/multicast/enabled": "false",
    "timestamping/enabled": "true",
    "connect/timeout_ms": "-1",
    "connect/exit_on_failure": "false",
    "connect/retry": "{period_init_ms: 50, period_max_ms: 500, period_increase_factor: 1.5}",
}


def _endpoints(config: zenoh.Config, key: str, mode: str) -> list[str]:
    value = json.loads(config.get_json(key))
    if isinstance(value, dict):
        value = value.get(mode, [])
    return [str(e) for e in value]


def _reachable(endpoint: str) -> str | None:
    """An endpoint a client on this host can connect to, from one the service listens on."""
    proto, _, rest = endpoint.partition("/")
    host, sep, port = rest.rpartition(":")
    if not sep or port in ("", "0"):
        return None  # a port the system chose: nobody knows it
    host = host.split("#", 1)[0]
    if host in ("0.0.0.0", "[::]", "localhost", ""):
        host = "127.0.0.1"
    return f"{proto}/{host}:{port.split('#', 1)[0]}"


def service_recorder_config(service: zenoh.Config) -> zenoh.Config:
    """A recorder beside the service, as a zenoh *client* of the service's own session.

    A peer serves its clients everything that passes through it (its
    peers' publications to it, its own, liveliness), and nobody else
    connects to a client: so the bridges need no link to the recorder, and
    it hears them even when they are on other hosts. The
    client connects to the endpoints the service listens on (or, for a
    service that listens nowhere, to the routers it connects to), and waits
    for them to come up.
    """
    mode = json.loads(service.get_json("mode"))
    targets = [t for e in _endpoints(service, "listen/endpoints", mode) if (t := _reachable(e))]
    if mode == "client" or not targets:
        targets = _endpoints(service, "connect/endpoints", mode)
    if not targets:
        raise ConfigError(
            "serve --record: the service neither listens on a known port nor connects anywhere, "
            "so a recorder cannot reach it; give --listen or --connect"
        )
    config = zenoh.Config()
    for key, value in {**_WAITING_CLIENT, "connect/endpoints": json.dumps(targets)}.items():
        config.insert_json5(key, value)
    return config


class BackgroundRecorder:
    """A recorder whose zenoh session opens in a thread of its own, as soon as its peer is up."""

    def __init__(self, config: zenoh.Config, writer: RecordingWriter, *, robot: str = "*") -> None:
        self.writer = writer
        self.robot = robot
        self.recorder: Recorder | None = None
        self.error: BaseException | None = None
        self._lock = threading.Lock()
        self._stopped = False
        self._thread = threading.Thread(target=self._open, args=(config,), name="recorder-open", daemon=True)
        self._thread.start()

    def _open(self, config: zenoh.Config) -> None:
        try:
            check_credential_files(config)
            session = zenoh.open(config)
        except Exception as exc:
            self.error = exc
            log.error("the recorder cannot open its zenoh session; nothing is recorded", error=str(exc))
            return
        with self._lock:
            if self._stopped:
                session.close()
                return
            self.recorder = Recorder(session, self.writer, robot=self.robot, owns_session=True)
            self.recorder.start()

    def wait_started(self, timeout: float) -> bool:
        self._thread.join(timeout)
        return self.recorder is not None

    def stop(self) -> None:
        with self._lock:
            self._stopped = True
            recorder = self.recorder
        if recorder is not None:
            recorder.stop()
        else:
            self.writer.close()
