"""The ``view`` subcommand: the live web view of every robot on the bus."""

from __future__ import annotations

import argparse
from collections.abc import Awaitable, Callable
from typing import TYPE_CHECKING

import anyio
import structlog
import zenoh

from pepper_pomdp.errors import ConfigError, PepperPomdpError
from pepper_pomdp.runtime.lifecycle import run_until_signalled
from pepper_pomdp.runtime.zenoh_config import add_zenoh_arguments, zenoh_config

if TYPE_CHECKING:
    from pepper_pomdp.view import View

__all__ = ["DEFAULT_LISTEN", "add_commands", "add_view_arguments", "make_view", "run_unwrapped"]

log = structlog.get_logger("pepper_pomdp.cli")

DEFAULT_LISTEN = "127.0.0.1:8470"  # pepper_pomdp.view.DEFAULT_PORT, without importing aiohttp here


def add_view_arguments(parser: argparse.ArgumentParser, *, default: str | None) -> None:
    """The view's flags, shared by ``view`` and ``serve`` (where the view is off by default)."""
    group = parser.add_argument_group(
        "live view", "the web page of every robot (needs: pip install 'pepper-pomdp[view]')"
    )
    group.add_argument(
        "--view-listen",
        default=default,
        metavar="HOST:PORT",
        help=f"where to serve the page (default: {default or 'no view'}; "
        f"e.g. {DEFAULT_LISTEN}; port 0 picks a free one)",
    )
    group.add_argument(
        "--view-history",
        type=int,
        default=50,
        metavar="N",
        help="turns shown in the page's charts and turn log (default 50)",
    )
    group.add_argument(
        "--view-credentials",
        metavar="FILE",
        help="user:password lines (the format of zenoh's usrpwd dictionary file); the page then "
        "asks for them (HTTP basic authentication: use TLS with it beyond a trusted network)",
    )
    group.add_argument(
        "--view-certificate",
        metavar="PEM",
        help="serve the page over HTTPS with this certificate "
        "(and its chain), e.g. the router's from deploy/make-test-ca.sh",
    )
    group.add_argument("--view-private-key", metavar="PEM", help="the private key of --view-certificate")
    group.add_argument(
        "--view-max-payload",
        type=int,
        default=64 * 1024,
        metavar="BYTES",
        help="a bus message larger than this is refused unread and counted (default 65536)",
    )
    group.add_argument(
        "--view-max-robots",
        type=int,
        default=1024,
        metavar="N",
        help="robots the view follows at most; more are counted and left out (default 1024)",
    )
    group.add_argument(
        "--view-max-memory",
        type=int,
        default=128,
        metavar="MIB",
        help="what every robot's event log may hold together, in MiB of JSON (default 128; "
        "one robot's is at most 4 MiB, and its share of this)",
    )
    group.add_argument(
        "--allow-open",
        action="store_true",
        help="serve the page (and in serve, the metrics) beyond loopback without credentials, to whoever reaches them",
    )


def make_view(zconf: zenoh.Config, args: argparse.Namespace) -> View:
    """The ``View`` these flags ask for; one clear error when aiohttp is missing or a flag is wrong."""
    from pepper_pomdp.runtime.access import check_exposure, is_loopback, load_credentials
    from pepper_pomdp.view import View, parse_listen, require_aiohttp, tls_context

    require_aiohttp()
    host, port = parse_listen(args.view_listen)
    for flag, value in (
        ("--view-history", args.view_history),
        ("--view-max-robots", args.view_max_robots),
        ("--view-max-memory", args.view_max_memory),
    ):
        if value < 1:
            raise ConfigError(f"{flag} {value}: must be at least 1")
    if args.view_max_payload < 1024:
        raise ConfigError(
            f"--view-max-payload {args.view_max_payload}: must be at least 1024 (a belief snapshot "
            "of the paper's model is about 1 KB)"
        )
    if (args.view_certificate is None) != (args.view_private_key is None):
        raise ConfigError("--view-certificate and --view-private-key go together")
    tls = tls_context(args.view_certificate, args.view_private_key) if args.view_certificate else None
    users = load_credentials(args.view_credentials) if args.view_credentials else None
    check_exposure(
        "--view-listen",
        args.view_listen,
        host,
        credentials=users,
        credentials_flag="--view-credentials",
        allow_open=args.allow_open,
    )
    if not is_loopback(host):
        if users is None:
            log.warning(
                "the view listens beyond loopback without credentials (--allow-open): whoever reaches it "
                "sees every robot",
                listen=args.view_listen,
            )
        elif tls is None:
            log.warning(
                "the view asks for credentials without TLS: they cross the network in clear", listen=args.view_listen
            )
    return View(
        zconf,
        host,
        port,
        history=args.view_history,
        credentials=users,
        tls=tls,
        max_payload=args.view_max_payload,
        max_robots=args.view_max_robots,
        max_bytes=args.view_max_memory * 1024 * 1024,
    )


def run_unwrapped(main: Callable[[], Awaitable[None]]) -> None:
    """``anyio.run(run_until_signalled, main)``, with an expected error raised as itself, not
    inside the task groups' exception group, so that the command line reports it in one line."""
    try:
        anyio.run(run_until_signalled, main)
    except Exception as exc:
        expected = _expected_in(exc)
        if expected is None:
            raise
        raise expected from None


def _expected_in(exc: BaseException) -> PepperPomdpError | None:
    if isinstance(exc, PepperPomdpError):
        return exc
    for inner in getattr(exc, "exceptions", ()):  # an exception group
        if (found := _expected_in(inner)) is not None:
            return found
    return None


def view_command(args: argparse.Namespace) -> int:
    view = make_view(zenoh_config("connect", None, args), args)

    async def main() -> None:
        async with anyio.create_task_group() as tg:
            url = await tg.start(view.run)
            print(f"view on {url}  (Ctrl-C to stop)", flush=True)

    run_unwrapped(main)
    return 0


def add_commands(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "view",
        help="a live web page of every robot: beliefs, evidence, actions, command status, health",
        description="Subscribe to the bus (pepper/*/state/*, cmd/action, evt/action and liveliness) and "
        "serve a page that shows, for every robot, each active stratum's belief as bars and as a chart "
        "over the last turns, the turn's evidence, the chosen action with its value and runner-up, the "
        "command's status, the service's and the bridge's liveliness, and drop counters. The page is "
        f"served on loopback ({DEFAULT_LISTEN}) unless told otherwise, with everything it needs (no "
        "internet access); the bus is reached like `watch` does. Needs: pip install 'pepper-pomdp[view]'.",
    )
    add_view_arguments(p, default=DEFAULT_LISTEN)
    add_zenoh_arguments(p)
    p.set_defaults(handler=view_command)
