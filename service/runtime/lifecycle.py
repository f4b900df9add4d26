"""Running a long-lived program until SIGINT or SIGTERM, then stopping cleanly.

The one way every long-lived command stops: the first SIGINT or SIGTERM
cancels the scope of the task group its parts run in, and each part's own
cleanup runs as the cancellation reaches it. No exception carries the stop,
and nothing polls for it.
"""

from __future__ import annotations

import signal
from collections.abc import Awaitable, Callable

import anyio
import anyio.abc
import structlog

__all__ = ["cancel_on_signal", "run_until_signalled"]

log = structlog.get_logger("pepper_pomdp")


async def cancel_on_signal(
    scope: anyio.CancelScope, *, task_status: anyio.abc.TaskStatus[None] = anyio.TASK_STATUS_IGNORED
) -> None:
    """Cancel ``scope`` at the first SIGINT or SIGTERM; started (``tg.start``) once the signals are caught,
    so that a signal sent as soon as the program says it is ready already stops it cleanly."""
    with anyio.open_signal_receiver(signal.SIGINT, signal.SIGTERM) as signals:
        task_status.started()
        async for signum in signals:
            log.info("stopping", signal=signal.Signals(signum).name)
            scope.cancel()
            return


async def run_until_signalled(main: Callable[[], Awaitable[None]]) -> None:
    """Run ``main`` until it returns or a SIGINT/SIGTERM arrives; cancelling it stops it."""
    async with anyio.create_task_group() as tg:
        await tg.start(cancel_on_signal, tg.cancel_scope)
        await main()
        tg.cancel_scope.cancel()
