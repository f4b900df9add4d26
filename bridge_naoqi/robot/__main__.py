"""``python -m bridge_naoqi.robot``: the robot side as a line-protocol server.

    python -m bridge_naoqi.robot --url tcp://127.0.0.1:9559 [--listen HOST:PORT | --stdio]
        [--vocabulary hello,goodbye] [--sonar] [--config settings.json] [--set NAME=JSON]

(from the folder holding a copied ``bridge_naoqi/``, as on the robot; where
the package is installed, ``python -m pepper_pomdp.bridge_naoqi.robot``:
the help names whichever was run.)

With ``--listen`` (default ``127.0.0.1:9600``, loopback only; port 0 picks a
free one) it prints one ready line on stdout,
``{"type": "listening", "host": ..., "port": ...}``, then serves clients
until SIGINT/SIGTERM. With ``--stdio`` stdout carries the protocol and
nothing else (what libqi would log there goes to stderr).
Logs go to stderr.
"""

import json
import logging
import optparse
import os
import signal
import sys
import threading

from .config import DEFAULTS, RobotConfig
from .link import NaoqiLink
from .server import LineServer
from .wire import DEFAULT_PORT, encode_line, parse_address

MYPY = False
if MYPY:  # typing is not in Python 2.7's standard library; mypy reads the type comments
    from typing import Any, Callable, Deque, Dict, List, Optional, Tuple  # noqa: F401  # novm

log = logging.getLogger("bridge_naoqi.robot")
# The module as it was run: bridge_naoqi.robot on the robot, pepper_pomdp.bridge_naoqi.robot installed.
PROG = "python -m %s" % (__package__ or "bridge_naoqi.robot")


def parse_args(argv=None):
    # type: (Optional[List[str]]) -> Any
    """Parse the command line (``optparse``: the same module on Python 2.7 and 3)."""
    parser = optparse.OptionParser(
        prog=PROG,
        usage="%prog [--url URL] [--listen HOST:PORT | --stdio] [options]",
        description="Pepper robot side of the bridge: NAOqi events and actions over JSON "
                    "lines. Settings for --set: " + ", ".join(name for name, _d, _h in DEFAULTS))
    parser.add_option("--url", help="NAOqi address (default tcp://127.0.0.1:9559)")
    parser.add_option("--listen", metavar="HOST:PORT", default=None,
                      help="serve the line protocol on TCP (default 127.0.0.1:%d)" % DEFAULT_PORT)
    parser.add_option("--stdio", action="store_true", default=False,
                      help="serve one client on stdin/stdout")
    parser.add_option("--vocabulary", action="append", default=None,
                      help="words for speech recognition, comma-separated (repeatable); the PC side "
                           "sends its own, which replace these")
    parser.add_option("--sonar", action="store_true", default=False,
                      help="also report the front sonar")
    parser.add_option("--config", help="JSON file of settings")
    parser.add_option("--set", action="append", default=[], metavar="NAME=VALUE",
                      help="one setting, VALUE as JSON (or a bare string); repeatable")
    parser.add_option("--log-level", dest="log_level", default="INFO")
    args, rest = parser.parse_args(argv)
    if rest:
        parser.error("unexpected arguments: %s" % " ".join(rest))
    if args.stdio and args.listen:
        parser.error("--listen and --stdio exclude each other")
    return args


def build_config(args):
    # type: (Any) -> RobotConfig
    settings = {}
    if args.config:
        with open(args.config) as handle:
            settings.update(json.load(handle))
    for item in args.set:
        name, _, value = item.partition("=")
        try:
            settings[name.strip()] = json.loads(value)
        except ValueError:
            settings[name.strip()] = value
    if args.url:
        settings["url"] = args.url
    if args.vocabulary:
        words = []  # type: List[str]
        for chunk in args.vocabulary:
            words.extend(w.strip() for w in chunk.split(",") if w.strip())
        settings["vocabulary"] = words
    if args.sonar:
        settings["sonar"] = True
    return RobotConfig(**settings)


def protocol_stdout():
    # type: () -> Any
    """Stdout kept for the protocol alone; file descriptor 1 then goes to stderr, so that what
    libqi logs there (it does, unless QI_LOG_LEVEL quiets it) cannot break the lines."""
    sys.stdout.flush()
    protocol = os.fdopen(os.dup(1), "wb")
    os.dup2(2, 1)
    return protocol


def main(argv=None):
    # type: (Optional[List[str]]) -> int
    args = parse_args(argv)
    logging.basicConfig(level=getattr(logging, str(args.log_level).upper(), logging.INFO),
                        stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        config = build_config(args)
    except (ValueError, TypeError, IOError) as exc:
        sys.stderr.write("bad settings: %s\n" % exc)
        return 2
    server = LineServer(NaoqiLink(config))
    stop = threading.Event()

    def on_signal(signum, _frame):
        log.info("signal %d: stopping", signum)
        stop.set()
        if args.stdio:
            server.close()
            raise SystemExit(0)
    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)

    try:
        if args.stdio:
            protocol = protocol_stdout()
            server.start()
            server.serve_stdio(stdout=protocol)
            return 0
        host, port = parse_address(args.listen or "", "127.0.0.1", DEFAULT_PORT)
        host, port = server.listen(host, port)
        server.start()
        out = getattr(sys.stdout, "buffer", sys.stdout)  # type: Any
        out.write(encode_line({"type": "listening", "host": host, "port": port}))
        out.flush()
        log.info("line protocol on %s:%d, robot %s", host, port, config.url)
        thread = threading.Thread(target=server.serve_tcp, name="line-accept")
        thread.daemon = True
        thread.start()
        while not stop.is_set():
            stop.wait(0.5)
        return 0
    finally:
        server.close()


if __name__ == "__main__":
    sys.exit(main())
