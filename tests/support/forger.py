"""A process that tries to command a robot it has no right to, with the product's own bus code.

    python -m tests.support.forger ROBOT SECONDS [--delay S] [zenoh flags of the programs ...]

Opens the programs' ``Bus`` (declared publishers, liveliness tokens) with the
zenoh flags given (``--zenoh-config``, ``--connect``, ``--cfg``), holds the
liveliness token ``pepper/ROBOT/alive/service`` as a service would, and
publishes an ``ActionCommand`` for ROBOT that says ``FORGED <n>`` every 100 ms
for SECONDS (after ``--delay`` seconds of holding the token only), as the
service publishes its commands (reliable). Prints
``forging`` once the session is open and ``sent N`` at the end; a session that
cannot be opened is the programs' one-line error and exit status 1.
"""

from __future__ import annotations

import argparse
import sys

import anyio

from pepper_pomdp.runtime.bus import Bus
from pepper_pomdp.runtime.exit_status import report_errors
from pepper_pomdp.runtime.zenoh_config import add_zenoh_arguments, zenoh_config
from pepper_pomdp.schemas import ActionCommand, encode, keys

FORGED = "FORGED"


async def forge(args: argparse.Namespace) -> None:
    async with Bus[None](zenoh_config("connect", None, args)) as bus:
        bus.token(keys.alive(args.robot, "service"))
        sys.stdout.write("forging\n")
        sys.stdout.flush()
        await anyio.sleep(args.delay)
        sent = 0
        with anyio.move_on_after(args.seconds):
            while True:
                sent += 1
                command = ActionCommand(
                    id=f"forged-{sent}",
                    robot=args.robot,
                    turn=sent,
                    stratum="dialogue",
                    action="Greet",
                    say=f"{FORGED} {sent}",
                )
                bus.put(keys.command(args.robot), encode(command), reliable=True)
                await anyio.sleep(0.1)
        sys.stdout.write(f"sent {sent}\n")
        sys.stdout.flush()


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="forger")
    parser.add_argument("robot")
    parser.add_argument("seconds", type=float)
    parser.add_argument("--delay", type=float, default=0.0)
    add_zenoh_arguments(parser)
    args = parser.parse_args(argv)
    return report_errors("forger", lambda: anyio.run(forge, args) or 0)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
