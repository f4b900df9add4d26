"""The live web view: every robot's beliefs, evidence, actions and health, pushed to a page.

``pepper-pomdp view`` (or ``serve --view-listen``) subscribes to the bus and
serves one page, with everything it needs (no CDN), over HTTP and a
WebSocket. ``fleet`` folds bus messages into what the page shows (``owners``:
who serves each robot; ``health``: health reports read as counters);
``server`` is the HTTP side, ``pages`` what each page is sent, ``listen`` the
address, TLS and credentials, ``refusals`` the log lines about refused input.
Needs the ``view`` extra (aiohttp).
"""

from pepper_pomdp.view.fleet import Fleet, RobotView, health_counters
from pepper_pomdp.view.server import (
    DEFAULT_PORT,
    View,
    beside,
    load_credentials,
    parse_listen,
    require_aiohttp,
    tls_context,
)

__all__ = [
    "DEFAULT_PORT",
    "Fleet",
    "RobotView",
    "View",
    "beside",
    "health_counters",
    "load_credentials",
    "parse_listen",
    "require_aiohttp",
    "tls_context",
]
