"""The deployment files, installed with the package as ``pepper_pomdp.deploy``.

``zenoh/`` holds the zenoh configurations of every topology, ``config/`` the
example service and bridge configurations, ``systemd/`` the units and their
drop-ins, and ``make-test-ca.sh`` the throw-away CA for trying mTLS. They are
installed beside the code so that ``pepper-pomdp router --config acl`` and
``pepper-pomdp init`` work from an installed package, without a checkout.
(The container files in ``docker/`` are for building an image from a
checkout and are not installed.)
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["DEPLOY", "ROUTER_CONFIGS", "ZENOH", "router_config_file"]

DEPLOY = Path(__file__).resolve().parent
ZENOH = DEPLOY / "zenoh"

#: The shipped router configurations by the short names ``pepper-pomdp router --config`` takes.
ROUTER_CONFIGS = {
    "plain": "router.json5",
    "acl": "router-acl.json5",
    "mtls": "router-mtls.json5",
    "fleet-a": "router-fleet-a.json5",
    "fleet-b": "router-fleet-b.json5",
}


def router_config_file(name: str) -> Path | None:
    """The shipped router configuration ``name`` names (``acl``, ``router-acl`` or
    ``router-acl.json5``), or ``None`` when it names none of them."""
    stem = name.removesuffix(".json5")
    if stem in ROUTER_CONFIGS:
        return ZENOH / ROUTER_CONFIGS[stem]
    for file in ROUTER_CONFIGS.values():
        if stem == file.removesuffix(".json5"):
            return ZENOH / file
    return None
