"""What the access-control tests share: the example credentials, client configs for the ACL router,
and the check that a denied publication never arrives where an allowed one does.

The router itself (``acl_router``) and the clients' configs and sessions are
fixtures in this folder's ``conftest.py``.
"""

from __future__ import annotations

import time

from tests.support.bus_publish import deliver as deliver_through_bus
from tests.support.bus_publish import publish
from tests.support.zenoh_router_proc import DEPLOY_ZENOH, Inbox, deploy_config, json5_str

__all__ = ["CREDENTIALS", "MARGIN", "acl_client", "credentials", "denied_then_allowed", "deliver_through_bus"]

MARGIN = 0.4  # seconds to wait, after a later allowed message arrived, for a denied one

CREDENTIALS = DEPLOY_ZENOH / "credentials.txt.example"


def credentials() -> dict[str, str]:
    """The example credentials file's users and their passwords."""
    pairs = {}
    for line in CREDENTIALS.read_text().splitlines():
        user, _, password = line.partition(":")
        pairs[user] = password
    return pairs


def acl_client(port: int, name: str, user: str | None = None, password: str | None = None):
    """The shipped client config ``name``, connecting to the ACL router on ``port`` (as ``user``, if given)."""
    overrides = {"connect/endpoints": f'["tcp/127.0.0.1:{port}"]'}
    if user is not None:
        overrides["transport/auth/usrpwd/user"] = json5_str(user)
        overrides["transport/auth/usrpwd/password"] = json5_str(
            password if password is not None else credentials()[user]
        )
    return deploy_config(name, overrides)


def denied_then_allowed(
    inbox: Inbox,
    denied: list[tuple[object, str]],
    allowed: tuple[object, str],
    tag: str,
) -> None:
    """Publish as each denied (config, key), then as the allowed one until it arrives; no denied one may.

    Every publication goes through the programs' Bus (declared publishers), as
    the service and the bridge publish.
    """
    for n, (config, key) in enumerate(denied):
        publish(config, key, [f"denied-{tag}-{n}"] * 3)
    deliver_through_bus(*allowed, inbox, f"allowed-{tag}")
    time.sleep(MARGIN)
    leaked = [p for p in inbox.payloads() if p.startswith(f"denied-{tag}-")]
    assert leaked == [], f"denied publications arrived: {leaked}"
