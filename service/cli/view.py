"""The ``view`` subcommand: the live web view of every robot on the bus."""

from __future__ import annotations

import argparse

import anyio

from pepper_pomdp.runtime.lifecycle import run_until_signalled
from pepper_pomdp.runtime.zenoh_config import ZenohFlags, add_zenoh_arguments, zenoh_config
from pepper_pomdp.serving import ViewSettings, make_view

__all__ = ["DEFAULT_LISTEN", "add_commands", "add_view_arguments", "view_settings"]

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


def view_settings(args: argparse.Namespace) -> ViewSettings:
    """The view's flags as the settings the view is made from."""
    return ViewSettings(
        listen=args.view_listen,
        history=args.view_history,
        credentials=args.view_credentials,
        certificate=args.view_certificate,
        private_key=args.view_private_key,
        max_payload=args.view_max_payload,
        max_robots=args.view_max_robots,
        max_memory=args.view_max_memory,
        allow_open=args.allow_open,
    )


def view_command(args: argparse.Namespace) -> int:
    view = make_view(zenoh_config("connect", None, ZenohFlags.from_arguments(args)), view_settings(args))

    async def main() -> None:
        async with anyio.create_task_group() as tg:
            url = await tg.start(view.run)
            print(f"view on {url}  (Ctrl-C to stop)", flush=True)

    anyio.run(run_until_signalled, main)  # an expected failure inside is said by the command's edge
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
