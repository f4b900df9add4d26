"""The adapter process: a ROS 2 node on rmw_zenoh, without ROS 2, beside the service on one zenoh bus.

In: each input topic's samples (``<domain>/<topic>/<type>/<hash>``, design.md
"Topic and Service name mapping to Zenoh key expressions") are checked (size,
attachment, type, CDR), made observations (``mapping``) and published on
``pepper/{robot}/obs/{modality}`` as the service's JSON. Out: the robot's
commands, results and belief snapshots become CDR on the output topics, each
sample with rmw_zenoh's attachment (design.md "Publishers").

The graph (design.md "Graph Cache"): a token for the node, one per publisher,
and one per subscription. An input pattern with ``*`` (one ROS4HRI id) is one
zenoh subscription, but ROS 2 has no wildcard subscriptions: the adapter
watches the publishers' tokens and declares a subscription token for each
concrete topic a publisher of the input's type appears on (as a ROS4HRI node
subscribes per id), and drops it when the last such publisher goes.

Threads: zenoh's callbacks only append to one bounded queue (the oldest item
is dropped and counted when it is full); one worker thread does everything
else, zenoh calls included (never from zenoh's own threads).

Every input refused is counted by cause (``counts``) and logged at most once
per cause per minute, with how many since the last line.
"""

from __future__ import annotations

import os
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import msgspec
import structlog
import zenoh

from pepper_pomdp.errors import ConfigError
from pepper_pomdp.ros2 import rmw, types
from pepper_pomdp.ros2.bag import BagWriter
from pepper_pomdp.ros2.mapping import OUTPUT_TYPES, SOURCES, Converter, Ros2Config, Skip, to_ros
from pepper_pomdp.runtime.zenoh_config import open_session
from pepper_pomdp.schemas import decoder_for, encode, keys

__all__ = ["CAUSES", "Adapter", "domain_id"]

log = structlog.get_logger("pepper_pomdp.ros2")

#: Why an input is refused: larger than ``max_payload``; no rmw_zenoh attachment; a topic's sample
#: of a type (or type definition) the adapter does not read; not the CDR of its type; CDR of its
#: type that makes no observation (a confidence of 2); more concrete topics than ``max_topics``;
#: the queue was full; the service's JSON was not its message.
CAUSES = (
    "over_cap",
    "attachment",
    "unknown_type",
    "malformed",
    "invalid",
    "too_many_topics",
    "overflow",
    "service_invalid",
)
#: Items the queue holds; beyond, the oldest is dropped (an observation is worth most when new).
QUEUE = 4096
LOG_INTERVAL = 60.0


def domain_id(config: Ros2Config, flag: int | None = None) -> int:
    """The ROS domain: the flag's, the configuration's, ``$ROS_DOMAIN_ID``, else 0."""
    if flag is not None:
        return flag
    if config.domain is not None:
        return config.domain
    text = os.environ.get("ROS_DOMAIN_ID", "").strip()
    if not text:
        return 0
    if not text.isdigit() or int(text) > 232:
        raise ConfigError(f"ROS_DOMAIN_ID={text[:40]!r}: expected a domain id from 0 to 232, as ROS 2 takes")
    return int(text)


@dataclass
class _Input:
    converter: Converter
    pattern: str  # the fully qualified topic, '*' for one chunk
    dds_type: str
    type_hash: str
    #: Concrete topic -> the publishers' tokens seen on it (its subscription token is held while any is).
    publishers: dict[str, set[str]] = field(default_factory=dict)


@dataclass
class _Output:
    name: str
    topic: str
    type_name: str
    publisher: Any
    gid: bytes
    sequence: int = 0


class Adapter:
    """Declares the node and its entities on entering, and takes them all down on leaving."""

    def __init__(
        self,
        config: Ros2Config,
        zconf: zenoh.Config,
        *,
        domain: int = 0,
        bag: BagWriter | None = None,
        clock: Callable[[], float] = time.time,
    ) -> None:
        self.config = config
        self.zconf = zconf
        self.domain = domain
        self.bag = bag
        self.clock = clock
        self.robot = config.robot
        self.counts: dict[str, int] = dict.fromkeys(CAUSES, 0)
        #: Observations published to the service, by modality; ROS 2 messages published, by output.
        self.sent: dict[str, int] = {}
        self.published: dict[str, int] = {}
        self.tokens: dict[str, Any] = {}
        self._logged: dict[str, tuple[float, int]] = {}
        self._queue: deque[tuple[str, Any, Any]] = deque()
        self._cond = threading.Condition()
        self._stopping = False
        self._worker: threading.Thread | None = None
        self._declared: list[Any] = []
        self._inputs: list[_Input] = []
        self._outputs: dict[str, list[_Output]] = {}
        self._obs_publishers: dict[str, Any] = {}
        self._entity = 0
        self._topic_count = 0
        self.session: zenoh.Session | None = None
        self.zid = ""

    # --- lifecycle --------------------------------------------------------------------------------

    def __enter__(self) -> Adapter:
        types.typestore()
        self.session = open_session(self.zconf)
        try:
            self._declare()
        except BaseException:
            self.close()
            raise
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        with self._cond:
            self._stopping = True
            self._cond.notify_all()
        if self._worker is not None:
            self._worker.join(timeout=5.0)
            self._worker = None
        for item in reversed(self._declared):
            try:
                item.undeclare()
            except Exception:  # already gone with a closing session
                pass
        self._declared.clear()
        for token in self.tokens.values():
            try:
                token.undeclare()
            except Exception:
                pass
        self.tokens.clear()
        if self.session is not None and not self.session.is_closed():
            self.session.close()

    def _next_id(self) -> int:
        self._entity += 1
        return self._entity

    def _token(self, key: str) -> None:
        assert self.session is not None
        if key not in self.tokens:
            self.tokens[key] = self.session.liveliness().declare_token(key)

    def _declare(self) -> None:
        session = self.session
        assert session is not None
        cfg = self.config
        self.zid = str(session.zid())
        ns = rmw.check_namespace(cfg.namespace)
        self._token(rmw.node_token(self.domain, self.zid, 0, ns, cfg.node))
        self._worker = threading.Thread(target=self._work, name="ros2 adapter", daemon=True)
        self._worker.start()
        # Out: a publisher (and its token) per output topic, fed by the service's keys.
        for name, topic in msgspec.structs.asdict(cfg.outputs).items():
            if not topic:
                continue
            topic = rmw.qualify(topic, ns)
            type_name = OUTPUT_TYPES[name]
            token = rmw.endpoint_token(self.domain, self.zid, 0, self._next_id(), "MP", ns, cfg.node, topic, type_name)
            publisher = session.declare_publisher(
                rmw.topic_key(self.domain, topic, type_name), congestion_control=zenoh.CongestionControl.BLOCK
            )
            self._declared.append(publisher)
            self._token(token)
            self._outputs.setdefault(SOURCES[name][0], []).append(
                _Output(name, topic, type_name, publisher, rmw.gid(token))
            )
        for channel in self._outputs:
            key = {"cmd": keys.command, "evt": keys.result, "state": keys.belief}[channel](self.robot)
            self._declared.append(session.declare_subscriber(key, self._pusher("out", channel)))
        # In: one zenoh subscription per input, of any type, so that a wrong one is seen and counted.
        for index, item in enumerate(cfg.inputs):
            pattern = rmw.qualify(item.topic, ns)
            entry = _Input(Converter(item, cfg), pattern, types.dds_type_name(item.type), types.type_hash(item.type))
            self._inputs.append(entry)
            key = f"{self.domain}/{pattern.strip('/')}/*/*"
            self._declared.append(session.declare_subscriber(key, self._pusher("in", index)))
            if "*" not in pattern:
                self._subscription_token(entry, pattern)
        if any("*" in entry.pattern for entry in self._inputs):
            self._declared.append(
                session.liveliness().declare_subscriber(
                    f"{rmw.ADMIN_SPACE}/{self.domain}/**", self._pusher("graph", None), history=True
                )
            )
        info = session.info
        if not list(info.routers_zid()) and not list(info.peers_zid()):
            log.warning(
                "ros2 adapter reaches no zenoh router or peer yet: is rmw_zenoh's router (or the "
                "service) running where --connect says? zenoh keeps trying"
            )
        log.info(
            "ros2 adapter ready",
            robot=self.robot,
            domain=self.domain,
            node=f"{ns}/{cfg.node}",
            inputs=[e.pattern for e in self._inputs],
            outputs=[o.topic for outs in self._outputs.values() for o in outs],
        )

    def _subscription_token(self, entry: _Input, topic: str) -> None:
        item = entry.converter.item
        self._token(
            rmw.endpoint_token(
                self.domain,
                self.zid,
                0,
                self._next_id(),
                "MS",
                rmw.check_namespace(self.config.namespace),
                self.config.node,
                topic,
                item.type,
            )
        )

    # --- the hand-off: zenoh's threads append, the worker takes ------------------------------------

    def _pusher(self, kind: str, tag: Any) -> Callable[[zenoh.Sample], None]:
        queue, cond = self._queue, self._cond

        def push(sample: zenoh.Sample) -> None:
            with cond:
                if len(queue) >= QUEUE:
                    queue.popleft()
                    self.counts["overflow"] += 1
                queue.append((kind, tag, sample))
                cond.notify()

        return push

    def _work(self) -> None:
        while True:
            with self._cond:
                self._cond.wait_for(lambda: bool(self._queue) or self._stopping)
                if self._stopping:
                    return
                batch = list(self._queue)
                self._queue.clear()
            for kind, tag, sample in batch:
                try:
                    if kind == "in":
                        self._inbound(self._inputs[tag], sample)
                    elif kind == "out":
                        self._outbound(tag, sample)
                    else:
                        self._graph(sample)
                except Exception:  # a bug: this item is lost, the next ones are taken
                    log.exception("internal error in the ros2 adapter; it goes on", key=str(sample.key_expr)[:160])
            self._report_overflow()

    def refuse(self, cause: str, key: str, error: str) -> None:
        """Count one refused input, and log it if it is the first of its cause this minute."""
        self.counts[cause] += 1
        self._log(cause, key, error)

    def _log(self, cause: str, key: str, error: str) -> None:
        now = time.monotonic()
        last = self._logged.get(cause)
        if last is not None and now < last[0] + LOG_INTERVAL:
            return
        since = self.counts[cause] - (last[1] if last is not None else 0)
        self._logged[cause] = (now, self.counts[cause])
        log.warning("ros2 input refused", cause=cause, key=key[:200], error=error[:300], count=since)

    def _report_overflow(self) -> None:
        """Overflows are counted on zenoh's threads; they are logged here, under the same rule."""
        if self.counts["overflow"] > self._logged.get("overflow", (0.0, 0))[1]:
            self._log("overflow", "", f"the adapter's queue of {QUEUE} items was full: the oldest were dropped")

    # --- in -----------------------------------------------------------------------------------------

    def _inbound(self, entry: _Input, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        size = len(sample.payload)
        if size > self.config.max_payload:
            self.refuse("over_cap", key, f"{size} bytes, more than max_payload = {self.config.max_payload}")
            return
        parts = key.split("/")
        topic = "/" + "/".join(parts[1:-2])
        if parts[-2] != entry.dds_type or parts[-1] != entry.type_hash:
            self.refuse(
                "unknown_type",
                key,
                f"{parts[-2]} ({parts[-1][:20]}…) on {topic}: this input reads "
                f"{entry.converter.item.type} ({entry.type_hash})",
            )
            return
        try:
            attachment = rmw.Attachment.decode(None if sample.attachment is None else sample.attachment.to_bytes())
        except rmw.AttachmentError as exc:
            self.refuse("attachment", key, str(exc))
            return
        payload = sample.payload.to_bytes()
        type_name = entry.converter.item.type
        try:
            msg = types.decode(payload, type_name, max_bytes=self.config.max_payload)
        except types.CdrError as exc:
            self.refuse("malformed", key, str(exc))
            return
        now = self.clock()
        if self.bag is not None:
            self.bag.write(topic, type_name, payload, time.time_ns())
        try:
            observation = entry.converter.convert(msg, now)
        except Skip:
            return
        except (ValueError, TypeError, msgspec.ValidationError) as exc:
            self.refuse("invalid", key, f"a {type_name} that makes no observation: {exc}")
            return
        if observation.stamp is None and attachment.source_timestamp > 0:
            observation.stamp = attachment.source_timestamp / 1e9
        self._send(entry.converter.modality, observation)

    def _send(self, modality: str, observation: msgspec.Struct) -> None:
        session = self.session
        assert session is not None
        publisher = self._obs_publishers.get(modality)
        if publisher is None:
            publisher = self._obs_publishers[modality] = session.declare_publisher(
                keys.observation(self.robot, modality),
                encoding=zenoh.Encoding.APPLICATION_JSON,
                congestion_control=zenoh.CongestionControl.BLOCK,
            )
            self._declared.append(publisher)
        publisher.put(encode(observation), timestamp=session.new_timestamp())
        self.sent[modality] = self.sent.get(modality, 0) + 1

    def _graph(self, sample: zenoh.Sample) -> None:
        token = rmw.parse_endpoint_token(str(sample.key_expr))
        if token is None or token.kind != "MP" or token.zid == self.zid:
            return
        alive = sample.kind == zenoh.SampleKind.PUT
        for entry in self._inputs:
            if (
                "*" not in entry.pattern
                or token.dds_type != entry.dds_type
                or token.type_hash != entry.type_hash
                or not _matches(entry.pattern, token.topic)
            ):
                continue
            seen = entry.publishers.get(token.topic)
            if alive:
                if seen is None:
                    if self._topic_count >= self.config.max_topics:
                        self.refuse(
                            "too_many_topics",
                            token.topic,
                            f"more than max_topics = {self.config.max_topics} topics followed",
                        )
                        continue
                    self._topic_count += 1
                    seen = entry.publishers[token.topic] = set()
                    self._subscription_token(entry, token.topic)
                seen.add(str(sample.key_expr))
            elif seen is not None:
                seen.discard(str(sample.key_expr))
                if not seen:
                    del entry.publishers[token.topic]
                    self._topic_count -= 1
                    self._drop_subscription_token(token.topic, entry)

    def _drop_subscription_token(self, topic: str, entry: _Input) -> None:
        marker = f"/MS/{rmw.mangle(rmw.check_namespace(self.config.namespace))}/{self.config.node}/{rmw.mangle(topic)}/"
        for key in [k for k in self.tokens if marker in k and f"/{entry.type_hash}/" in k]:
            self.tokens.pop(key).undeclare()

    # --- out ----------------------------------------------------------------------------------------

    def _outbound(self, channel: str, sample: zenoh.Sample) -> None:
        key = str(sample.key_expr)
        outputs = self._outputs[channel]
        kind = SOURCES[outputs[0].name][1]
        size = len(sample.payload)
        if size > self.config.max_payload:
            self.refuse("over_cap", key, f"{size} bytes, more than max_payload = {self.config.max_payload}")
            return
        try:
            message = decoder_for(kind).decode(sample.payload.to_bytes())
        except (msgspec.DecodeError, ValueError) as exc:
            self.refuse("service_invalid", key, str(exc))
            return
        now = self.clock()
        for out in outputs:
            cdr = types.encode(to_ros(out.name, message, now), out.type_name)
            out.sequence += 1
            stamp = time.time_ns()
            if self.bag is not None:  # first: whatever a subscriber got is in the recording
                self.bag.write(out.topic, out.type_name, cdr, stamp)
            out.publisher.put(cdr, attachment=rmw.Attachment(out.sequence, stamp, out.gid).encode())
            self.published[out.name] = self.published.get(out.name, 0) + 1


def _matches(pattern: str, topic: str) -> bool:
    want, got = pattern.split("/"), topic.split("/")
    return len(want) == len(got) and all(w == "*" or w == g for w, g in zip(want, got, strict=True))
