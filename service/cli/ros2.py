"""The ``ros2`` subcommand: the adapter between the service's keys and ROS 2 topics on rmw_zenoh."""

from __future__ import annotations

import argparse
import signal
import threading
from types import FrameType
from typing import TYPE_CHECKING

from pepper_pomdp.cli.options import non_negative_int, positive_float
from pepper_pomdp.cli.stopping import wait_until_set
from pepper_pomdp.errors import ConfigError
from pepper_pomdp.runtime.zenoh_config import add_zenoh_arguments, zenoh_config

if TYPE_CHECKING:
    from pepper_pomdp.ros2 import Ros2Config

__all__ = ["add_commands"]


def add_commands(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "ros2",
        help="map a robot's observations, commands and beliefs to ROS 2 topics (rmw_zenoh)",
        description="A ROS 2 node on rmw_zenoh's zenoh bus, with no ROS 2 installed: ROS4HRI topics "
        "(faces' expressions, voices' speech, persons' engagement) and naoqi_driver2's sonar and touch "
        "become observations on pepper/ROBOT/obs/*; the robot's commands, results and belief snapshots "
        "are published as ROS 2 messages. By default it connects to tcp/127.0.0.1:7447, where rmw_zenoh's "
        "router (or the service) listens. Stops cleanly on SIGINT/SIGTERM.",
    )
    p.add_argument(
        "--config",
        metavar="FILE",
        help="the topic mapping (TOML); default: ROS4HRI and naoqi_driver2's topics (see --print-config)",
    )
    p.add_argument("--robot", help="the service's robot id these topics are about (overrides the configuration)")
    p.add_argument(
        "--domain",
        type=non_negative_int,
        metavar="ID",
        help="the ROS domain id (default: the configuration's, else $ROS_DOMAIN_ID, else 0)",
    )
    p.add_argument("--namespace", help="the node's ROS namespace, e.g. /pepper1 (overrides the configuration)")
    p.add_argument(
        "--record",
        metavar="DIR",
        help="also record every ROS 2 message sent and received into a new "
        "rosbag2 folder DIR (MCAP storage: ros2msg schemas, CDR messages)",
    )
    p.add_argument(
        "--export",
        nargs="+",
        metavar="RECORDING",
        help="no bus: write the commands, results and beliefs "
        "of the service's recordings (MCAP files, or folders of them) into the --record folder, as the "
        "adapter would have published them, and exit",
    )
    p.add_argument(
        "--duration",
        type=positive_float,
        metavar="SECONDS",
        help="stop after this long (default: run until SIGINT/SIGTERM)",
    )
    p.add_argument("--print-config", action="store_true", help="print the default mapping (TOML) and exit")
    p.add_argument(
        "--types", action="store_true", help="print each ROS 2 type the adapter uses with its type hash and exit"
    )
    add_zenoh_arguments(p)
    p.set_defaults(handler=ros2_command)


def ros2_command(args: argparse.Namespace) -> int:
    from pepper_pomdp.ros2 import DEFAULT_CONFIG, Adapter, domain_id, load_ros2_config

    if args.print_config:
        print(DEFAULT_CONFIG, end="")
        return 0
    if args.types:
        from pepper_pomdp.ros2.mapping import CONVERTERS, OUTPUT_TYPES
        from pepper_pomdp.ros2.types import dds_type_name, type_hash

        for name in sorted({*CONVERTERS, *OUTPUT_TYPES.values()}):
            print(f"{name}  {dds_type_name(name)}  {type_hash(name)}")
        return 0
    config = load_ros2_config(args.config)
    if args.export:
        return _export(args, config)
    overrides = {k: v for k, v in (("robot", args.robot), ("namespace", args.namespace)) if v is not None}
    if overrides:
        import msgspec

        from pepper_pomdp.ros2 import rmw
        from pepper_pomdp.schemas import keys

        try:
            keys.check_robot_id(overrides.get("robot", config.robot))
            rmw.check_namespace(overrides.get("namespace", config.namespace))
        except ValueError as exc:
            raise ConfigError(f"--robot/--namespace: {exc}") from None
        config = msgspec.structs.replace(config, **overrides)
    bag = None
    if args.record:
        from pepper_pomdp.ros2 import BagWriter

        bag = BagWriter(args.record)
    stop = threading.Event()

    def on_signal(signum: int, frame: FrameType | None) -> None:
        stop.set()

    previous = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        with Adapter(
            config, zenoh_config("connect", None, args), domain=domain_id(config, args.domain), bag=bag
        ) as adapter:
            wait_until_set(stop, args.duration)
        refused = {cause: n for cause, n in adapter.counts.items() if n}
        from pepper_pomdp.ros2.adapter import log

        log.info("ros2 adapter stopped", observations=adapter.sent, published=adapter.published, refused=refused)
    finally:
        for s, old in previous.items():
            signal.signal(s, old)
        if bag is not None:
            bag.close()
    return 0


def _export(args: argparse.Namespace, config: Ros2Config) -> int:
    if not args.record:
        raise ConfigError("--export writes into a new rosbag2 folder: give it with --record DIR")
    from pepper_pomdp.ros2 import BagWriter
    from pepper_pomdp.ros2.export import export_recordings
    from pepper_pomdp.runtime.recording import recording_files

    files = recording_files(args.export)
    with BagWriter(args.record) as bag:
        counts = export_recordings(files, bag, config)
    print(
        f"{args.record}: {counts.messages} ROS 2 messages for {len(counts.robots)} robot(s) from {len(files)} "
        f"file(s); {counts.skipped} other messages left out" + (f", {counts.invalid} invalid" if counts.invalid else "")
    )
    return 0
