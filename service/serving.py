"""The running ``serve``: the dialogue on the bus with its metrics endpoint, recorder and live view, as one.

``RunningService.prepare`` checks every setting and builds every part, so
that a bad flag, file or address is refused in one line before anything
listens; ``RunningService.run`` runs the parts in one task group until the
first SIGINT or SIGTERM cancels its scope (``runtime.lifecycle``). An
expected failure of any part leaves ``run`` inside the task group's
exception group, for the command's edge (``runtime.exit_status``) to say.

The live view's settings and the ``View`` they make live here too: ``serve``
starts the view beside the dialogue, ``view`` on its own.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import anyio
import anyio.abc
import msgspec
import structlog
import zenoh

from pepper_pomdp.config import load_config
from pepper_pomdp.errors import ConfigError
from pepper_pomdp.runtime.lifecycle import cancel_on_signal
from pepper_pomdp.runtime.logs import LogFormat, configure_logging
from pepper_pomdp.runtime.recorder import BackgroundRecorder, service_recorder_config
from pepper_pomdp.runtime.recording import SERVICE_METADATA
from pepper_pomdp.runtime.rotation import FileRotation
from pepper_pomdp.runtime.zenoh_config import ZenohFlags, zenoh_config

if TYPE_CHECKING:
    from pepper_pomdp.app import DialogueService
    from pepper_pomdp.config import ServiceConfig
    from pepper_pomdp.runtime.metrics import MetricsEndpoint
    from pepper_pomdp.view import View

__all__ = ["RunningService", "ServeSettings", "ViewSettings", "make_view", "start_service_recorder"]

log = structlog.get_logger("pepper_pomdp.cli")


@dataclass(frozen=True, kw_only=True)
class ViewSettings:
    """The live view's flags (``--view-*``, ``--allow-open``), checked when the view is made."""

    listen: str  # HOST:PORT
    history: int = 50  # turns in the charts and the turn log
    credentials: str | None = None  # a file of user:password lines
    certificate: str | None = None  # PEM, for HTTPS
    private_key: str | None = None
    max_payload: int = 64 * 1024  # bytes
    max_robots: int = 1024
    max_memory: int = 128  # MiB of every robot's event log together
    allow_open: bool = False  # beyond loopback without credentials


@dataclass(frozen=True, kw_only=True)
class ServeSettings:
    """Everything ``serve`` was asked for on its command line."""

    config: str | None = None  # the service configuration (TOML); None: the defaults
    log_format: LogFormat = "auto"  # "auto": the configuration's
    log_level: str | None = None  # None: the configuration's
    zenoh: ZenohFlags = field(default_factory=ZenohFlags)
    record: str | None = None  # a directory of MCAP files
    metrics_listen: str | None = None  # HOST:PORT
    metrics_credentials: str | None = None  # a file of user:password lines
    allow_open: bool = False  # metrics beyond loopback without credentials
    view: ViewSettings | None = None  # None: no live view


def make_view(zconf: zenoh.Config, settings: ViewSettings) -> View:
    """The ``View`` these settings ask for; one clear error when aiohttp is missing or a setting is wrong."""
    from pepper_pomdp.runtime.access import check_exposure, is_loopback, load_credentials
    from pepper_pomdp.view import View, parse_listen, require_aiohttp, tls_context

    require_aiohttp()
    host, port = parse_listen(settings.listen)
    for flag, value in (
        ("--view-history", settings.history),
        ("--view-max-robots", settings.max_robots),
        ("--view-max-memory", settings.max_memory),
    ):
        if value < 1:
            raise ConfigError(f"{flag} {value}: must be at least 1")
    if settings.max_payload < 1024:
        raise ConfigError(
            f"--view-max-payload {settings.max_payload}: must be at least 1024 (a belief snapshot "
            "of the paper's model is about 1 KB)"
        )
    if (settings.certificate is None) != (settings.private_key is None):
        raise ConfigError("--view-certificate and --view-private-key go together")
    tls = None
    if settings.certificate and settings.private_key is not None:
        tls = tls_context(settings.certificate, settings.private_key)
    users = load_credentials(settings.credentials) if settings.credentials else None
    check_exposure(
        "--view-listen",
        settings.listen,
        host,
        credentials=users,
        credentials_flag="--view-credentials",
        allow_open=settings.allow_open,
    )
    if not is_loopback(host):
        if users is None:
            log.warning(
                "the view listens beyond loopback without credentials (--allow-open): whoever reaches it "
                "sees every robot",
                listen=settings.listen,
            )
        elif tls is None:
            log.warning(
                "the view asks for credentials without TLS: they cross the network in clear", listen=settings.listen
            )
    return View(
        zconf,
        host,
        port,
        history=settings.history,
        credentials=users,
        tls=tls,
        max_payload=settings.max_payload,
        max_robots=settings.max_robots,
        max_bytes=settings.max_memory * 1024 * 1024,
    )


def start_service_recorder(
    directory: str, service_config: zenoh.Config, settings: ServiceConfig | None = None
) -> BackgroundRecorder:
    """``serve --record DIR``: a recorder of every robot in the service's process, a zenoh client of the service.

    With ``settings``, every file also keeps the service's configuration, which ``replay --check`` uses.
    """
    writer = FileRotation().writer(directory)
    if settings is not None:
        writer.metadata[SERVICE_METADATA] = {
            "config": msgspec.json.encode(settings).decode(),
            "source": settings.source,
        }
    return BackgroundRecorder(service_recorder_config(service_config), writer)


def _metrics_endpoint(settings: ServeSettings) -> MetricsEndpoint | None:
    if not settings.metrics_listen:
        if settings.metrics_credentials:
            raise ConfigError("--metrics-credentials goes with --metrics-listen")
        return None
    from pepper_pomdp.runtime.access import load_credentials
    from pepper_pomdp.runtime.metrics import MetricsEndpoint

    users = load_credentials(settings.metrics_credentials) if settings.metrics_credentials else None
    return MetricsEndpoint(settings.metrics_listen, credentials=users, allow_open=settings.allow_open)


class RunningService:
    """One ``serve`` from start to stop: the dialogue service (its bus), its metrics endpoint, its
    recorder and its live view.

    The dialogue, the recorder and the view each run as a task of one task
    group; the metrics endpoint is the dialogue's (it stops it on its way
    out). The first SIGINT or SIGTERM cancels the group's scope: that is the
    only way it stops, apart from a part that fails.
    """

    def __init__(
        self,
        dialogue: DialogueService,
        *,
        metrics: MetricsEndpoint | None = None,
        recorder: BackgroundRecorder | None = None,
        view: View | None = None,
    ) -> None:
        self.dialogue = dialogue
        self.metrics = metrics
        self.view = view
        self._recorder = recorder

    @classmethod
    def prepare(cls, settings: ServeSettings) -> RunningService:
        """Every part built, in the order their errors are said: the configuration, the view's and the
        metrics' settings (before the model loads, which takes a while), the model and policy, then the
        metrics' address (taken or not) and the recorder."""
        from pepper_pomdp.app import DialogueService
        from pepper_pomdp.brain import load_brain

        config = load_config(settings.config)
        configure_logging(
            config.log.format if settings.log_format == "auto" else settings.log_format,
            settings.log_level or config.log.level,
        )
        zconf = zenoh_config("listen", config.zenoh, settings.zenoh)
        view = None
        if settings.view is not None:
            from pepper_pomdp.view import beside

            view = make_view(beside(zconf), settings.view)
        metrics = _metrics_endpoint(settings)
        model, policy = load_brain(config)
        dialogue = DialogueService(config, zconf, model, policy)
        if metrics is not None:
            metrics.start()  # a bad or taken address is refused here, before anything listens on the bus
            dialogue.metrics, dialogue.metrics_listen = metrics, settings.metrics_listen
        try:
            recorder = start_service_recorder(settings.record, zconf, config) if settings.record else None
        except BaseException:
            if metrics is not None:
                metrics.stop()
            raise
        return cls(dialogue, metrics=metrics, recorder=recorder, view=view)

    def run(self) -> None:
        """Serve until SIGINT or SIGTERM; every part stopped, the recording's file closed, when it returns."""
        try:
            anyio.run(self._run_parts)
        finally:
            # Already done by the group, unless Ctrl-C came before its signals were caught.
            self._stop_recorder()
            if self.metrics is not None:
                self.metrics.stop()

    async def _run_parts(self) -> None:
        dialogue_stopped = anyio.Event()
        async with anyio.create_task_group() as parts:
            await parts.start(cancel_on_signal, parts.cancel_scope)
            await parts.start(self._serve_dialogue, dialogue_stopped)
            if self._recorder is not None:  # recording since it was made; this task stops it
                await parts.start(self._record_until, dialogue_stopped)
            if self.view is not None:
                # Beside the service once it listens (it logs "view ready"); on a thread and an
                # event loop of its own, so that its pages never wait in line with the dialogue.
                await parts.start(self.view.run_in_thread)

    async def _serve_dialogue(
        self, stopped: anyio.Event, *, task_status: anyio.abc.TaskStatus[None] = anyio.TASK_STATUS_IGNORED
    ) -> None:
        try:
            await self.dialogue.run(task_status=task_status)
        finally:
            stopped.set()

    async def _record_until(
        self, dialogue_stopped: anyio.Event, *, task_status: anyio.abc.TaskStatus[None] = anyio.TASK_STATUS_IGNORED
    ) -> None:
        """Keep recording until the group stops, and then until the dialogue has closed its bus:
        the recording keeps what the service said up to its end, and its file is then closed."""
        task_status.started()
        try:
            await anyio.sleep_forever()
        finally:
            with anyio.CancelScope(shield=True):
                await dialogue_stopped.wait()
                await anyio.to_thread.run_sync(self._stop_recorder)

    def _stop_recorder(self) -> None:
        recorder, self._recorder = self._recorder, None
        if recorder is not None:
            recorder.stop()
