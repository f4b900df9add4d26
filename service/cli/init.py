"""``pepper-pomdp init``: commented configurations to start from, each loading as written.

    pepper-pomdp init service [-o service.toml] [--router HOST[:PORT]]
    pepper-pomdp init bridge  [-o bridge.toml]  [--router HOST[:PORT]] [--robot r1] [--robot-url URL]
    pepper-pomdp init robot   [-o robot.json]   [--url tcp://127.0.0.1:9559]
    pepper-pomdp init secured DIR [--auth acl|mtls] [--router-host HOST] [--robots r1 r2 ...]

``secured`` writes a whole topology: a router configuration, the service's and
each robot bridge's configurations (TOML, and the zenoh client file each
names), a watcher's zenoh file, and the credentials: random passwords
(``acl``) or a test CA and certificates made on the spot with openssl
(``mtls``, by the shipped ``make-test-ca.sh``). The zenoh files are the
shipped ones of ``deploy/zenoh/`` with their endpoints, passwords and file
paths filled in; every path they name is absolute (``--prefix``: where the
files will be on the hosts, by default where they are written).

The single files' text is in ``init_templates``, the secured topology in
``init_secured``, and writing and reading back in ``init_files``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from pepper_pomdp.cli.init_files import check_free, check_loads, write_file
from pepper_pomdp.cli.init_secured import secured_command
from pepper_pomdp.cli.init_templates import (
    DEFAULT_PORT,
    bridge_toml,
    check_robot,
    robot_json,
    service_toml,
    zenoh_table_for,
)

__all__ = ["add_commands"]


def add_commands(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser(
        "init",
        help="write commented configurations: service, bridge, robot side, or a secured topology",
        description="Write a commented configuration to start from: the service's (service.toml), the "
        "bridge's (bridge.toml), the robot side's (robot.json), or a secured topology (a router, the "
        "service, the bridges and a watcher, with passwords or test certificates made here). Each file "
        "loads as written. For one machine by default; --router / --router-host name another host. "
        "Existing files are kept unless --force.",
    )
    kinds = p.add_subparsers(dest="kind", required=True, metavar="KIND")

    def common(q: argparse.ArgumentParser, default: str) -> None:
        q.add_argument(
            "-o",
            "--output",
            default=default,
            metavar="FILE",
            help=f"where to write it (default {default}; - for stdout)",
        )
        q.add_argument("--force", action="store_true", help="overwrite an existing file")
        q.set_defaults(handler=init_command)

    q = kinds.add_parser(
        "service",
        help="the dialogue service's configuration (pepper-pomdp serve --config)",
        description="A commented service.toml: robots served, model and policy, what the "
        "robots hear and do, zenoh and logs. One machine (a zenoh peer on "
        "tcp/127.0.0.1:7447) unless --router names a router.",
    )
    common(q, "service.toml")
    q.add_argument("--router", metavar="HOST[:PORT]", help="be a zenoh client of the router there")

    q = kinds.add_parser(
        "bridge",
        help="the NAOqi bridge's configuration (pepper-bridge --config)",
        description="A commented bridge.toml: the robot, what commands may make it do, "
        "zenoh and logs. One machine (connects to the service's peer on tcp/127.0.0.1:7447) "
        "unless --router names a router.",
    )
    common(q, "bridge.toml")
    q.add_argument("--router", metavar="HOST[:PORT]", help="be a zenoh client of the router there")
    q.add_argument("--robot", default="r1", help="the robot's id on the bus (default r1)")
    q.add_argument(
        "--robot-url",
        default="tcp://127.0.0.1:9559",
        help="NAOqi's address (default tcp://127.0.0.1:9559, where virtual-pepper listens)",
    )

    q = kinds.add_parser(
        "robot",
        help="the robot side's settings (python -m bridge_naoqi.robot --config)",
        description="The robot side's settings as JSON (which has no comments: the "
        "settings are described by python -m bridge_naoqi.robot --help, and each "
        "written here is one that is commonly changed).",
    )
    common(q, "robot.json")
    q.add_argument("--url", default="tcp://127.0.0.1:9559", help="NAOqi's address, as seen from the robot")

    q = kinds.add_parser(
        "secured",
        help="a router with passwords or mutual TLS, and the service's, bridges' and a watcher's files",
        description="A secured topology in DIR: router.json5 (access control; passwords or mutual TLS), "
        "service.toml and service-zenoh.json5, bridge-ROBOT.toml and bridge-ROBOT-zenoh.json5 per robot, "
        "watch-zenoh.json5, and credentials.txt (random passwords) or tls/ (a test CA and certificates, "
        "made with openssl). On one machine by default (the router on loopback); with --router-host the "
        "router listens on every interface and the clients connect to that host.",
    )
    q.add_argument("dir", metavar="DIR", help="the folder to write into (made if missing)")
    q.add_argument(
        "--auth",
        choices=("acl", "mtls"),
        default="acl",
        help="user names and passwords (acl, default) or client certificates (mtls)",
    )
    q.add_argument(
        "--router-host",
        default="127.0.0.1",
        metavar="HOST",
        help="the router's address or host name as the clients reach it (default 127.0.0.1: "
        "everything on this machine)",
    )
    q.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"the router's port (default {DEFAULT_PORT})")
    q.add_argument(
        "--robots",
        nargs="+",
        default=["r1"],
        metavar="ID",
        help="robot ids, one bridge each, each allowed its own keys only (default r1)",
    )
    q.add_argument(
        "--prefix",
        metavar="PATH",
        help="where DIR's files will be on the hosts, for the paths written into them "
        "(default: DIR as given here, made absolute)",
    )
    q.add_argument("--force", action="store_true", help="overwrite existing files")
    q.set_defaults(handler=init_command)


def init_command(args: argparse.Namespace) -> int:
    if args.kind == "secured":
        return secured_command(args)
    if args.kind == "service":
        text = service_toml(zenoh_table_for(args.router, "service"))
    elif args.kind == "bridge":
        check_robot(args.robot)
        text = bridge_toml(args.robot, args.robot_url, zenoh_table_for(args.router, "bridge"))
    else:
        text = robot_json(args.url)
    if args.output == "-":
        sys.stdout.write(text)
        return 0
    path = Path(args.output)
    check_free([path], args.force)
    write_file(path, text)
    check_loads(path)
    print(f"wrote {path}")
    return 0
