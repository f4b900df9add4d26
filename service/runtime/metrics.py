"""The Prometheus endpoint of ``serve --metrics-listen HOST:PORT`` (prometheus-client).

Metrics (all counters since start, except the gauge):

- ``pepper_pomdp_dropped_total{robot, cause}``: inputs a robot's dialogue did
  not use (overflow, late, duplicate, invalid, over_cap);
- ``pepper_pomdp_refused_total{reason}``: inputs no robot took (invalid_key,
  robot_cap, not_served, overflow of a robot not served);
- ``pepper_pomdp_observations_total{robot}``, ``pepper_pomdp_commands_total{robot}``,
  ``pepper_pomdp_commands_lost_total{robot}``;
- ``pepper_pomdp_robots`` (gauge) and ``pepper_pomdp_robots_expired_total``;
- the robot cap: ``pepper_pomdp_robots_cap``, ``pepper_pomdp_robots_waiting``
  (heard, not served for want of room), ``pepper_pomdp_robots_bridged``
  (served with their bridge up), all gauges, and
  ``pepper_pomdp_robots_evicted_total`` (robots with no bridge let go for one
  with a bridge); refusals for want of room are ``refused_total{reason="robot_cap"}``;
- sharing the robots (``[fleet] share``): ``pepper_pomdp_robots_owned``
  (gauge), the robots this instance serves, those rendezvous hashing gives
  it (``schemas.ownership``; every robot it serves when it does not share),
  and ``pepper_pomdp_services_sharing`` (gauge), the services holding a
  sharing token that this instance sees, itself included (0 when it does not
  share). The latter is read from the fleet the endpoint is given
  (``fleet``: its ``share`` and ``members``), and left out while it has none;
  summed over the instances, ``robots_owned`` is every robot served once.

Only robot ids the service serves become label values, so a flood of made-up
ids cannot grow the endpoint. A scrape reads the latest ``Snapshot`` the event
loop published (once a second), never the loop's own dictionaries.

Access: beyond loopback the endpoint needs credentials (``--metrics-credentials``,
``user:password`` lines, asked for with HTTP basic authentication, as a
Prometheus ``basic_auth`` scrape sends them) unless ``--allow-open`` says to
serve it to whoever reaches it; wrong credentials are rate-limited per client
address (``runtime.access.Gate``): 429 with ``Retry-After``, checked no more.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Collection, Iterable, Iterator
from typing import Any, Protocol

from pepper_pomdp.errors import ConfigError
from pepper_pomdp.runtime.access import Gate, check_exposure
from pepper_pomdp.runtime.health import Snapshot

__all__ = ["MetricsEndpoint", "Sharing", "parse_listen"]


class Sharing(Protocol):
    """What the endpoint reads of the fleet (``dialogue.fleet.Fleet``) about sharing the robots.

    Read from the endpoint's thread: a bool and the size of a set, each one read of a
    reference the loop replaces or a length it changes in one step.
    """

    @property
    def share(self) -> bool: ...

    @property
    def members(self) -> Collection[str]: ...


def parse_listen(text: str) -> tuple[str, int]:
    """``HOST:PORT`` (``[::1]:9464`` for IPv6) as (host, port); ConfigError saying what is wrong."""
    host, sep, port = text.rpartition(":")
    host = host.strip("[]")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ConfigError(f"--metrics-listen {text!r}: expected HOST:PORT, e.g. 127.0.0.1:9464")
    return host, int(port)


class MetricsEndpoint:
    """An HTTP server thread answering ``/metrics`` from the latest snapshot.

    ``credentials`` (user → password): every request needs one of them. Beyond
    loopback without credentials, ConfigError unless ``allow_open``. ``fleet``
    (or the attribute, set later): where ``pepper_pomdp_services_sharing`` comes from.
    """

    def __init__(
        self,
        listen: str,
        *,
        credentials: dict[str, str] | None = None,
        allow_open: bool = False,
        fleet: Sharing | None = None,
    ) -> None:
        self.host, self.port = parse_listen(listen)
        check_exposure(
            "--metrics-listen",
            listen,
            self.host,
            credentials=credentials,
            credentials_flag="--metrics-credentials",
            allow_open=allow_open,
        )
        self.gate = Gate(credentials) if credentials else None
        self.snapshot = Snapshot()
        self.fleet = fleet
        self._server: Any = None

    def start(self) -> None:
        import threading
        from wsgiref.simple_server import make_server

        from prometheus_client import CollectorRegistry, make_wsgi_app
        from prometheus_client.exposition import ThreadingWSGIServer, _SilentHandler

        registry = CollectorRegistry(auto_describe=False)
        registry.register(self)
        app = make_wsgi_app(registry)
        if self.gate is not None:
            app = _guarded(app, self.gate)

        class Server(ThreadingWSGIServer):
            address_family = _family(self.host)

        try:
            self._server = make_server(self.host, self.port, app, Server, handler_class=_SilentHandler)
        except OSError as exc:
            raise ConfigError(
                f"--metrics-listen {self.host}:{self.port}: cannot listen: {exc.strerror or exc}"
            ) from None
        threading.Thread(target=self._server.serve_forever, name="metrics", daemon=True).start()
        if self.port == 0:
            self.port = self._server.server_address[1]

    def stop(self) -> None:
        if self._server is not None:
            self._server.shutdown()
            self._server.server_close()
            self._server = None

    def collect(self) -> Iterator[Any]:
        from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily

        snap = self.snapshot  # one reference read: the loop replaces it whole
        dropped = CounterMetricFamily(
            "pepper_pomdp_dropped", "Inputs a robot's dialogue did not use, by cause", labels=["robot", "cause"]
        )
        observations = CounterMetricFamily("pepper_pomdp_observations", "Observations decoded", labels=["robot"])
        commands = CounterMetricFamily("pepper_pomdp_commands", "Commands published", labels=["robot"])
        lost = CounterMetricFamily("pepper_pomdp_commands_lost", "Commands with no result in time", labels=["robot"])
        for r in snap.robots:
            for cause, n in r.dropped.items():
                dropped.add_metric([r.robot, cause], n)
            observations.add_metric([r.robot], r.observations)
            commands.add_metric([r.robot], r.commands)
            lost.add_metric([r.robot], r.lost)
        refused = CounterMetricFamily("pepper_pomdp_refused", "Inputs no robot took, by reason", labels=["reason"])
        for reason, n in snap.refused.items():
            refused.add_metric([reason], n)
        yield from (dropped, observations, commands, lost, refused)
        yield GaugeMetricFamily("pepper_pomdp_robots", "Robots being served", value=len(snap.robots))
        yield CounterMetricFamily("pepper_pomdp_robots_expired", "Robots forgotten after idling", value=snap.expired)
        cap = snap.fleet
        yield GaugeMetricFamily(
            "pepper_pomdp_robots_cap", "Robots served at once beyond those listed, at most", value=cap.cap
        )
        yield GaugeMetricFamily(
            "pepper_pomdp_robots_waiting", "Robots heard and not served for want of room", value=cap.waiting
        )
        yield GaugeMetricFamily("pepper_pomdp_robots_bridged", "Robots served whose bridge is up", value=cap.bridged)
        yield CounterMetricFamily(
            "pepper_pomdp_robots_evicted", "Robots with no bridge let go for one with a bridge", value=cap.evicted
        )
        yield from self._sharing(snap)

    def _sharing(self, snap: Snapshot) -> Iterator[Any]:
        from prometheus_client.core import GaugeMetricFamily

        # The robots it serves are the ones it holds pepper/{robot}/alive/service for: with
        # [fleet] share, exactly those the rendezvous hashing over the sharing services gives it.
        yield GaugeMetricFamily(
            "pepper_pomdp_robots_owned",
            "Robots this instance serves: with [fleet] share, those rendezvous hashing over the sharing services gives it",
            value=len(snap.robots),
        )
        fleet = self.fleet
        if fleet is not None:
            yield GaugeMetricFamily(
                "pepper_pomdp_services_sharing",
                "Services sharing the robots that this instance sees, itself included (0 when it does not share)",
                value=len(fleet.members) if fleet.share else 0,
            )


WSGIApp = Callable[[dict[str, Any], Callable[..., Any]], Iterable[bytes]]


def _guarded(app: WSGIApp, gate: Gate) -> WSGIApp:
    """``app`` behind the gate: 401 asking for credentials, 429 after too many wrong ones."""

    def guarded(environ: dict[str, Any], start_response: Callable[..., Any]) -> Iterable[bytes]:
        verdict, wait = gate.check(environ.get("HTTP_AUTHORIZATION"), environ.get("REMOTE_ADDR"))
        if verdict == "ok":
            return app(environ, start_response)
        if verdict == "too_many":
            start_response(
                "429 Too Many Requests", [("Content-Type", "text/plain"), ("Retry-After", str(math.ceil(wait)))]
            )
            return [b"too many wrong credentials from this address: wait and try again\n"]
        start_response(
            "401 Unauthorized",
            [("Content-Type", "text/plain"), ("WWW-Authenticate", 'Basic realm="pepper-pomdp metrics"')],
        )
        return [b"credentials needed\n"]

    return guarded


def _family(host: str) -> int:
    import socket

    return socket.AF_INET6 if ":" in host else socket.AF_INET
