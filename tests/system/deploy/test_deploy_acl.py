"""Access control on the router, for real on loopback: (d) usrpwd + ACL, (e) mTLS + ACL.

The router runs router-acl.json5 (or router-mtls.json5) as shipped, with the
listen endpoint moved to a free loopback port and file paths pointed at test
files: for (d) the shipped credentials.txt.example itself, whose example
passwords the shipped client configs carry (``acl_router`` in this folder's
conftest.py); for (e) certificates made by deploy/make-test-ca.sh.

Publications go through the programs' own Bus (declared publishers, as the
service and the bridge publish; tests/support/bus_publish.py), and an
allowed path must carry every message, not only the first: a declared
publisher that is never told of its subscriber gets its first message
through and none after it. The whole dialogue through these routers, with
the real programs, is in test_deploy_dialogue.py; what several services sharing
the robots need of them, in test_deploy_acl_sharing.py.

What zenoh does, and what these tests hold it to:
  - a denied put is dropped at the router, silently: put() returns, nothing
    arrives. So every "denied" check is made on the receiving side, after an
    allowed message sent later on the same path has arrived, plus a margin;
  - a client with no credentials, a wrong password, an unknown user, no
    client certificate or one from another CA is refused while the session
    opens: zenoh.open() raises zenoh.ZError ("Unable to connect to any of
    [...]") at once (client mode gives up after one attempt).
"""

from __future__ import annotations

import re
import shutil
import subprocess
import time
from collections.abc import Iterator
from contextlib import ExitStack
from pathlib import Path

import pytest

from tests.support.zenoh_router_proc import REPO, Inbox, ZenohProcess, deploy_config, free_port, json5_str
from tests.system.deploy.acl_support import (
    CREDENTIALS,
    MARGIN,
    acl_client,
    credentials,
    deliver_through_bus,
    denied_then_allowed,
)

zenoh = pytest.importorskip("zenoh")

pytestmark = pytest.mark.timeout(60)

REFUSAL_BOUND = 5.0  # zenoh.open() of a refused client must fail within this (measured: ~1-100 ms)


def _assert_refused(config) -> float:
    """zenoh.open(config) raises ZError within REFUSAL_BOUND; how long it took."""
    start = time.monotonic()
    with pytest.raises(zenoh.ZError, match="Unable to connect"):
        session = zenoh.open(config)
        session.close()
    elapsed = time.monotonic() - start
    assert elapsed < REFUSAL_BOUND, elapsed
    return elapsed


# --- the shipped files agree with each other ------------------------------------------------------


def _subject_usernames(name: str) -> set[str]:
    import json

    acl = json.loads(deploy_config(name).get_json("access_control"))
    return {u for subject in acl["subjects"] for u in subject.get("usernames") or []}


def test_credentials_example_is_plain_user_password_lines() -> None:
    """zenoh's dictionary has no comments: a '# ...:...' line would be an account. Keep it bare."""
    lines = CREDENTIALS.read_text().splitlines()
    assert lines, "empty credentials example"
    for line in lines:
        assert re.fullmatch(r"[A-Za-z0-9_.-]+:\S+", line), line
    users = set(credentials())
    assert _subject_usernames("router-acl.json5") <= users
    assert "pepper-watch" in users


def test_both_secured_routers_have_the_same_rules() -> None:
    """(d) and (e) differ only in how a subject is known: user name or certificate common name."""
    import json

    acl, mtls = (
        json.loads(deploy_config(name).get_json("access_control")) for name in ("router-acl.json5", "router-mtls.json5")
    )
    assert acl["rules"] == mtls["rules"]
    assert acl["policies"] == mtls["policies"]
    names = {s["id"]: s.get("usernames") for s in acl["subjects"]}
    assert names == {s["id"]: s.get("cert_common_names") for s in mtls["subjects"]}
    # Every subject is named (none matches every client), and every rule a policy names exists.
    assert all(names.values()), names
    rule_ids = {rule["id"] for rule in acl["rules"]}
    assert {r for policy in acl["policies"] for r in policy["rules"]} == rule_ids


@pytest.mark.parametrize(
    ("name", "user"), [("service-client-acl.json5", "pepper-service"), ("bridge-client-acl.json5", "pepper-bridge-r1")]
)
def test_acl_client_configs_match_the_example_credentials(name: str, user: str) -> None:
    import json

    usrpwd = json.loads(deploy_config(name).get_json("transport/auth/usrpwd"))
    assert usrpwd["user"] == user
    assert usrpwd["password"] == credentials()[user]
    assert usrpwd["password"].startswith("CHANGE-ME")


# --- (d) user names and passwords -----------------------------------------------------------------


def test_d_only_the_service_commands_the_robot(acl_sessions, acl_configs) -> None:
    s, c = acl_sessions, acl_configs
    commands = Inbox()
    s["bridge"].declare_subscriber("pepper/r1/cmd/action", commands)
    denied_then_allowed(
        commands,
        denied=[
            (c["bridge2"], "pepper/r1/cmd/action"),
            (c["watch"], "pepper/r1/cmd/action"),
        ],  # another bridge, a watcher
        allowed=(c["service"], "pepper/r1/cmd/action"),
        tag="cmd",
    )


def test_d_each_bridge_publishes_its_own_robots_observations_and_events_only(acl_sessions, acl_configs) -> None:
    s, c = acl_sessions, acl_configs
    observations, events = Inbox(), Inbox()
    s["service"].declare_subscriber("pepper/*/obs/*", observations)  # as the service subscribes
    s["service"].declare_subscriber("pepper/*/evt/action", events)
    denied_then_allowed(
        observations,
        denied=[(c["watch"], "pepper/r1/obs/touch"), (c["bridge2"], "pepper/r1/obs/touch")],
        allowed=(c["bridge"], "pepper/r1/obs/touch"),
        tag="obs",
    )
    denied_then_allowed(
        events,
        denied=[(c["watch"], "pepper/r1/evt/action"), (c["bridge"], "pepper/r2/evt/action")],
        allowed=(c["bridge2"], "pepper/r2/evt/action"),
        tag="evt",
    )


def test_d_a_watcher_reads_the_beliefs_only(acl_sessions, acl_configs) -> None:
    s, c = acl_sessions, acl_configs
    beliefs, snooped, other_robot = Inbox(), Inbox(), Inbox()
    s["watch"].declare_subscriber("pepper/*/state/**", beliefs)
    s["watch"].declare_subscriber("pepper/*/obs/**", snooped)  # refused by the router
    s["bridge2"].declare_subscriber("pepper/r1/state/belief", other_robot)  # refused: r1 is not r2's
    denied_then_allowed(
        beliefs,
        denied=[(c["bridge"], "pepper/r1/state/belief")],
        allowed=(c["service"], "pepper/r1/state/belief"),
        tag="state",
    )
    assert other_robot.items == []
    # Observations flow (the service gets them) but never to the watcher.
    observations = Inbox()
    s["service"].declare_subscriber("pepper/*/obs/**", observations)
    deliver_through_bus(c["bridge"], "pepper/r1/obs/speech", observations, "speech")
    time.sleep(MARGIN)
    assert snooped.items == []


def test_d_a_subscription_must_fit_inside_one_allowed_key(acl_router: int, acl_sessions, acl_configs) -> None:
    """pepper/r1/** spans obs/, evt/ and cmd/: no single rule covers it, so it gets nothing."""
    s = acl_sessions
    narrow, wide = Inbox(), Inbox()
    s["service"].declare_subscriber("pepper/r1/obs/*", narrow)
    # A session of its own: within one session, a sample that came in for an
    # allowed subscriber is also handed to the session's other matching ones.
    with zenoh.open(acl_client(acl_router, "service-client-acl.json5")) as other:
        other.declare_subscriber("pepper/r1/**", wide)
        deliver_through_bus(acl_configs["bridge"], "pepper/r1/obs/touch", narrow, "wide")
        time.sleep(MARGIN)
        assert wide.items == []


def test_d_liveliness_tokens_only_for_ones_own_role(acl_sessions) -> None:
    s = acl_sessions
    alive = Inbox()
    s["watch"].liveliness().declare_subscriber("pepper/*/alive/**", alive, history=True)
    forged = s["bridge"].liveliness().declare_token("pepper/r9/alive/service")  # denied
    bridge_token = s["bridge"].liveliness().declare_token("pepper/r1/alive/bridge")
    service_token = s["service"].liveliness().declare_token("pepper/r1/alive/service")
    want = {"pepper/r1/alive/bridge", "pepper/r1/alive/service"}
    assert alive.wait_for(lambda items: want <= {i.key for i in items}, 10), alive.items
    time.sleep(MARGIN)
    assert {i.key for i in alive.items} == want
    replies = s["watch"].liveliness().get("pepper/*/alive/**", timeout=2)
    assert {str(r.ok.key_expr) for r in replies if r.ok is not None} == want
    for token in (forged, bridge_token, service_token):
        token.undeclare()


def _catalogue_keys(session, key: str) -> list[str]:
    return sorted(str(r.ok.key_expr) for r in session.get(key, timeout=2.0) if r.ok is not None)


def test_d_each_bridge_gets_its_own_robots_catalogue_and_reports_its_own_health(acl_sessions, acl_configs) -> None:
    s, c = acl_sessions, acl_configs

    def answer(query) -> None:  # as the service answers for any robot id (a reply from zenoh's thread is fine here)
        query.reply(query.key_expr, b'{"version": "v"}')

    queryable = s["service"].declare_queryable("pepper/*/cfg/catalogue", answer)
    try:
        deadline = time.monotonic() + 10
        while not _catalogue_keys(s["bridge"], "pepper/r1/cfg/catalogue") and time.monotonic() < deadline:
            time.sleep(0.1)
        assert _catalogue_keys(s["bridge"], "pepper/r1/cfg/catalogue") == ["pepper/r1/cfg/catalogue"]
        assert _catalogue_keys(s["bridge2"], "pepper/r2/cfg/catalogue") == ["pepper/r2/cfg/catalogue"]
        assert _catalogue_keys(s["bridge"], "pepper/r2/cfg/catalogue") == []  # not r1's to ask
        assert _catalogue_keys(s["watch"], "pepper/r1/cfg/catalogue") == []
    finally:
        queryable.undeclare()
    # The service's catalogue put at start, on its own robots' keys and on the wildcard one.
    announced = Inbox()
    s["bridge"].declare_subscriber("pepper/r1/cfg/catalogue", announced)
    deliver_through_bus(c["service"], "pepper/r1/cfg/catalogue", announced, "cfg")
    deliver_through_bus(c["service"], "pepper/*/cfg/catalogue", announced, "cfg-any")
    # The bridge's health: its own robot's key only; the watchers read it.
    health = Inbox()
    s["watch"].declare_subscriber("pepper/*/state/**", health)
    denied_then_allowed(
        health,
        denied=[(c["bridge2"], "pepper/r1/state/bridge"), (c["bridge"], "pepper/r1/state/belief")],
        allowed=(c["bridge"], "pepper/r1/state/bridge"),
        tag="hearing",
    )


def test_d_the_services_fleet_health_reaches_the_watchers_from_the_service_only(acl_sessions, acl_configs) -> None:
    s, c = acl_sessions, acl_configs
    health = Inbox()
    s["watch"].declare_subscriber("pepper/@service/*/health", health)
    denied_then_allowed(
        health,
        denied=[(c["bridge"], "pepper/@service/0123abcd/health"), (c["watch"], "pepper/@service/0123abcd/health")],
        allowed=(c["service"], "pepper/@service/0123abcd/health"),
        tag="fleet",
    )


@pytest.mark.parametrize(
    ("user", "password"),
    [(None, None), ("pepper-service", "wrong-password"), ("mallory", "CHANGE-ME-service"), ("pepper-service", "")],
    ids=["no-credentials", "wrong-password", "unknown-user", "empty-password"],
)
def test_d_unauthenticated_clients_cannot_connect(acl_router: int, user, password) -> None:
    config = deploy_config("service-client.json5", {"connect/endpoints": f'["tcp/127.0.0.1:{acl_router}"]'})
    if user is not None:
        config.insert_json5("transport/auth/usrpwd/user", json5_str(user))
        config.insert_json5("transport/auth/usrpwd/password", json5_str(password))
    _assert_refused(config)


# --- (e) mutual TLS, subjects by certificate common name ----------------------------------------


@pytest.fixture(scope="module")
def test_ca(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    if shutil.which("openssl") is None:
        pytest.skip("openssl is not installed: cannot make test certificates")
    if shutil.which("bash") is None:
        pytest.skip("bash is not installed: cannot run deploy/make-test-ca.sh")
    script = REPO / "deploy" / "make-test-ca.sh"
    good = tmp_path_factory.mktemp("ca")
    rogue = tmp_path_factory.mktemp("rogue-ca")
    for directory in (good, rogue):
        result = subprocess.run(
            ["bash", str(script), str(directory), "r1", "r2"], capture_output=True, text=True, timeout=60
        )
        assert result.returncode == 0, result.stderr
    return {"good": good, "rogue": rogue}


def test_make_test_ca_makes_what_the_configs_name(test_ca: dict[str, Path]) -> None:
    names = {p.name for p in test_ca["good"].iterdir()}
    for stem in ("router", "pepper-service", "pepper-bridge-r1", "pepper-bridge-r2", "pepper-watch"):
        assert {f"{stem}.pem", f"{stem}.key"} <= names, stem
    assert "ca.pem" in names
    text = subprocess.run(
        ["openssl", "x509", "-in", str(test_ca["good"] / "router.pem"), "-noout", "-text"],
        capture_output=True,
        text=True,
        check=True,
        timeout=30,
    ).stdout
    assert "DNS:localhost" in text and "IP Address:127.0.0.1" in text
    assert (test_ca["good"] / "pepper-service.key").stat().st_mode & 0o077 == 0


@pytest.fixture(scope="module")
def mtls_router(test_ca: dict[str, Path]) -> Iterator[int]:
    ca = test_ca["good"]
    port = free_port()
    overrides = {
        "listen/endpoints": f'["tls/127.0.0.1:{port}"]',
        "transport/link/tls/root_ca_certificate": json5_str(str(ca / "ca.pem")),
        "transport/link/tls/listen_certificate": json5_str(str(ca / "router.pem")),
        "transport/link/tls/listen_private_key": json5_str(str(ca / "router.key")),
    }
    with ZenohProcess("router-mtls.json5", overrides):
        yield port


def _mtls_client(port: int, name: str, ca_dir: Path, cn: str | None, trust: Path | None = None):
    """A shipped mTLS client config with the test CA's files; cn None: no client certificate."""
    overrides = {
        "connect/endpoints": f'["tls/127.0.0.1:{port}"]',
        "transport/link/tls/root_ca_certificate": json5_str(str((trust or ca_dir) / "ca.pem")),
    }
    if cn is None:
        overrides["transport/link/tls/enable_mtls"] = "false"
        overrides["transport/link/tls/connect_certificate"] = "null"
        overrides["transport/link/tls/connect_private_key"] = "null"
    else:
        overrides["transport/link/tls/connect_certificate"] = json5_str(str(ca_dir / f"{cn}.pem"))
        overrides["transport/link/tls/connect_private_key"] = json5_str(str(ca_dir / f"{cn}.key"))
    return deploy_config(name, overrides)


def test_e_mtls_only_the_service_certificate_commands(mtls_router: int, test_ca: dict[str, Path]) -> None:
    ca = test_ca["good"]
    with ExitStack() as stack:

        def open_as(name: str, cn: str):
            return stack.enter_context(zenoh.open(_mtls_client(mtls_router, name, ca, cn)))

        service = open_as("service-client-mtls.json5", "pepper-service")
        bridge = open_as("bridge-client-mtls.json5", "pepper-bridge-r1")
        commands, observations = Inbox(), Inbox()
        bridge.declare_subscriber("pepper/r1/cmd/action", commands)
        service.declare_subscriber("pepper/*/obs/**", observations)

        def config(name: str, cn: str):
            return _mtls_client(mtls_router, name, ca, cn)

        watcher, other_bridge = (
            config("bridge-client-mtls.json5", "pepper-watch"),
            config("bridge-client-mtls.json5", "pepper-bridge-r2"),
        )
        denied_then_allowed(
            commands,
            denied=[(watcher, "pepper/r1/cmd/action"), (other_bridge, "pepper/r1/cmd/action")],
            allowed=(config("service-client-mtls.json5", "pepper-service"), "pepper/r1/cmd/action"),
            tag="mtls-cmd",
        )
        denied_then_allowed(
            observations,
            denied=[(watcher, "pepper/r1/obs/touch"), (other_bridge, "pepper/r1/obs/touch")],
            allowed=(config("bridge-client-mtls.json5", "pepper-bridge-r1"), "pepper/r1/obs/touch"),
            tag="mtls-obs",
        )


def test_e_mtls_client_without_certificate_cannot_connect(mtls_router: int, test_ca: dict[str, Path]) -> None:
    _assert_refused(_mtls_client(mtls_router, "service-client-mtls.json5", test_ca["good"], None))


def test_e_mtls_certificate_from_another_ca_cannot_connect(mtls_router: int, test_ca: dict[str, Path]) -> None:
    """A 'pepper-service' certificate that the router's CA did not sign."""
    config = _mtls_client(
        mtls_router, "service-client-mtls.json5", test_ca["rogue"], "pepper-service", trust=test_ca["good"]
    )
    _assert_refused(config)


def test_e_mtls_plain_tcp_cannot_connect(mtls_router: int) -> None:
    config = deploy_config("service-client.json5", {"connect/endpoints": f'["tcp/127.0.0.1:{mtls_router}"]'})
    _assert_refused(config)
