"""``pepper-bridge``: connect one Pepper to the zenoh bus.

    pepper-bridge --robot pepper --robot-url tcp://192.168.1.20:9559      # NAOqi 2.5, qi in this process
    pepper-bridge --robot pepper --robot-side 192.168.1.20:9600           # robot side on the robot's Python 2.7

Stops cleanly on SIGINT/SIGTERM. Expected failures print one line and exit 1.
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Sequence

import anyio

from pepper_pomdp import __version__
from pepper_pomdp.errors import ConfigError
from pepper_pomdp.runtime.exit_status import (
    complete_if_asked,
    leave_without_finalising,
    report_errors,
)
from pepper_pomdp.runtime.lifecycle import run_until_signalled
from pepper_pomdp.runtime.logs import configure_logging
from pepper_pomdp.runtime.zenoh_config import add_zenoh_arguments, zenoh_config
from pepper_pomdp.schemas import keys

from .config import BridgeConfig, load_bridge_config, require_qi
from .robot.link import RobotLink

__all__ = ["build_parser", "main"]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="pepper-bridge",
        description="Turn Pepper's NAOqi events into observations on pepper/{robot}/obs/*, carry out "
        "the commands of pepper/{robot}/cmd/action and report on pepper/{robot}/evt/action, with the "
        "vocabulary and actions of the service's catalogue (pepper/{robot}/cfg/catalogue). By default "
        "connects to a service on tcp/127.0.0.1:7447 (zenoh peer, loopback only).",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    parser.add_argument("--config", metavar="FILE", help="the bridge configuration (TOML); every setting has a default")
    parser.add_argument("--robot", help="the robot's id on the bus (default: pepper)")
    parser.add_argument(
        "--robot-url", metavar="URL", help="NAOqi address for in-process qi, e.g. tcp://HOST:9559 (NAOqi 2.5)"
    )
    parser.add_argument(
        "--robot-user",
        metavar="USER",
        help="NAOqi 2.9 login (with --robot-url tcps://HOST:9503); the password comes from "
        "the PEPPER_ROBOT_PASSWORD environment variable",
    )
    parser.add_argument(
        "--robot-side",
        metavar="HOST:PORT",
        help="use the robot side running elsewhere (python -m bridge_naoqi.robot --listen) "
        "over its line protocol instead of in-process qi",
    )
    parser.add_argument("--log-format", choices=("auto", "console", "json"))
    parser.add_argument("--log-level", choices=("debug", "info", "warning", "error"))
    add_zenoh_arguments(parser)
    return parser


def _link(config: BridgeConfig) -> RobotLink:
    """The robot link the configuration asks for."""
    if config.robot_side:
        from .robot.lineproto import LineProtoLink
        from .robot.wire import parse_address

        host, port = parse_address(config.robot_side)
        return LineProtoLink(host, port)
    from .robot.link import NaoqiLink

    require_qi(f"talking to NAOqi at {config.robot_url}")
    settings = dict(config.robot_settings)
    if "url" in settings:
        raise ConfigError(f"{config.source}: robot_settings: give the robot's address as robot_url, not url")
    if settings.get("user") and not settings.get("password"):
        settings["password"] = os.environ.get("PEPPER_ROBOT_PASSWORD", "")
    try:
        return NaoqiLink(url=config.robot_url, **settings)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{config.source}: robot_settings: {exc}") from None


def main(argv: Sequence[str] | None = None) -> int:
    complete_if_asked(build_parser)  # the shell's completion, then exit
    args = build_parser().parse_args(argv)
    os.environ.setdefault("QI_LOG_LEVEL", "error")
    return report_errors("pepper-bridge", lambda: _run(args))


def _run(args: argparse.Namespace) -> int:
    if args.robot is not None:
        try:
            keys.check_robot_id(args.robot)
        except ValueError as exc:
            raise ConfigError(f"--robot: {exc}") from None
    config = load_bridge_config(args.config)
    for name in ("robot", "robot_url", "robot_side"):
        if getattr(args, name):
            setattr(config, name, getattr(args, name))
    if args.robot_user:
        config.robot_settings["user"] = args.robot_user
    config.check()
    configure_logging(args.log_format or config.log.format, args.log_level or config.log.level)
    from .bridge import Bridge

    # The bridge gives the link its vocabulary (the shipped defaults, then the service's
    # catalogue's) on every route, the robot side's too.
    bridge = Bridge(config, zenoh_config("connect", config.zenoh, args), _link(config))
    anyio.run(run_until_signalled, bridge.run)
    return 0


def entry_point() -> None:
    """The ``pepper-bridge`` command."""
    # The robot link is closed by now; a qi client can abort in libqi during
    # interpreter finalisation, so leave without finalising.
    leave_without_finalising(main())


if __name__ == "__main__":
    entry_point()
