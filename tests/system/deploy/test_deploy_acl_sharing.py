"""Access control for services sharing the robots (deploy/README.md (f)), for real on loopback through
router-acl.json5 (router-mtls.json5 has the same rules: test_deploy_acl.py holds them equal).

The services' tokens (``pepper/@service/{id}``, ``…/shared``, ``…/leaving``),
every robot's beliefs, and the hand-overs (``Handover`` on
``pepper/{robot}/state/owner``): a service publishes them, the other services
and that robot's bridge get them, and no bridge or watcher can forge them.
Publications go through the programs' own Bus (declared publishers), on the
keys the programs use (``schemas.keys``); see test_deploy_acl.py for what a
"denied" check waits for.
"""

from __future__ import annotations

import time

import pytest

from pepper_pomdp.schemas import keys
from tests.support.zenoh_router_proc import Inbox
from tests.system.deploy.acl_support import MARGIN, deliver_through_bus, denied_then_allowed

zenoh = pytest.importorskip("zenoh")

pytestmark = pytest.mark.timeout(60)


def test_d_services_sharing_the_robots_see_each_other_and_the_bridges_see_them(acl_sessions) -> None:
    s = acl_sessions
    by_bridge, by_service = Inbox(), Inbox()
    s["bridge"].liveliness().declare_subscriber("pepper/@service/*/shared", by_bridge, history=True)
    s["service"].liveliness().declare_subscriber("pepper/@service/*/shared", by_service, history=True)
    token = s["service"].liveliness().declare_token("pepper/@service/0123abcd/shared")
    forged = s["bridge2"].liveliness().declare_token("pepper/@service/forged/shared")  # a bridge shares nothing
    try:
        for inbox in (by_bridge, by_service):
            assert inbox.wait_for(lambda items: any(i.key == "pepper/@service/0123abcd/shared" for i in items), 10)
        time.sleep(MARGIN)
        assert {i.key for i in by_bridge.items} == {"pepper/@service/0123abcd/shared"}
    finally:
        forged.undeclare()
        token.undeclare()


def test_d_several_service_instances_with_the_one_service_user_see_each_other_and_no_watcher_does(
    acl_sessions, acl_configs
) -> None:
    """deploy/README.md (f): every instance authenticates as pepper-service; each holds its sharing token
    and sees the others', and the bridges see them all. A watcher is given none of them (so a live
    view through this router shows no owners)."""
    s = acl_sessions
    with zenoh.open(acl_configs["service"]) as second:  # another instance, the same user and password
        by_first, by_second, by_bridge, by_watcher = Inbox(), Inbox(), Inbox(), Inbox()
        for session, inbox in ((s["service"], by_first), (second, by_second), (s["bridge"], by_bridge)):
            session.liveliness().declare_subscriber("pepper/@service/*/shared", inbox, history=True)
        s["watch"].liveliness().declare_subscriber("pepper/@service/*/shared", by_watcher, history=True)
        first_token = s["service"].liveliness().declare_token("pepper/@service/aaaa0001/shared")
        second_token = second.liveliness().declare_token("pepper/@service/bbbb0002/shared")
        both = {"pepper/@service/aaaa0001/shared", "pepper/@service/bbbb0002/shared"}
        try:
            for inbox in (by_first, by_second, by_bridge):
                assert inbox.wait_for(lambda items: both <= {i.key for i in items}, 10), inbox.items
            time.sleep(MARGIN)
            assert by_watcher.items == []
        finally:
            first_token.undeclare()
            second_token.undeclare()


def test_d_a_stopping_service_s_leaving_token_reaches_the_other_services_and_the_bridges_only(
    acl_sessions, acl_configs
) -> None:
    """As its sharing token: the other instances and every bridge see it (they stop giving it robots);
    a bridge cannot forge one, and a watcher is given none."""
    s = acl_sessions
    leaving = keys.service_leaving("aaaa0001")
    with zenoh.open(acl_configs["service"]) as second:
        by_service, by_bridge, by_other_bridge, by_watcher = Inbox(), Inbox(), Inbox(), Inbox()
        watched = ((second, by_service), (s["bridge"], by_bridge), (s["bridge2"], by_other_bridge))
        for session, inbox in (*watched, (s["watch"], by_watcher)):
            session.liveliness().declare_subscriber(keys.service_leaving("*"), inbox, history=True)
        token = s["service"].liveliness().declare_token(leaving)
        forged = s["bridge2"].liveliness().declare_token(keys.service_leaving("forged"))
        try:
            for _, inbox in watched:
                assert inbox.wait_for(lambda items: any(i.key == leaving for i in items), 10), inbox.items
            time.sleep(MARGIN)
            for inbox in (by_service, by_bridge):  # (r2's bridge sees its own forgery: its session's own)
                assert {i.key for i in inbox.items} == {leaving}
            assert by_watcher.items == []
        finally:
            forged.undeclare()
            token.undeclare()


def test_d_a_services_handover_reaches_the_other_services_that_robots_bridge_and_the_watchers(
    acl_sessions, acl_configs
) -> None:
    """A Handover of r1 on pepper/r1/state/owner: the services subscribe to every robot's
    (pepper/*/state/owner), r1's bridge to r1's; r2's bridge may not subscribe to r1's."""
    s, c = acl_sessions, acl_configs
    by_service, by_bridge, by_other_bridge, by_watcher = Inbox(), Inbox(), Inbox(), Inbox()
    s["service"].declare_subscriber(keys.handover("*"), by_service)  # as a sharing service subscribes
    s["bridge"].declare_subscriber(keys.handover("r1"), by_bridge)  # as r1's bridge subscribes
    s["bridge2"].declare_subscriber(keys.handover("r1"), by_other_bridge)  # refused: r1 is not r2's
    s["watch"].declare_subscriber("pepper/*/state/*", by_watcher)  # as the live view subscribes
    deliver_through_bus(c["service"], keys.handover("r1"), by_service, "handover")
    for inbox in (by_bridge, by_watcher):
        assert inbox.wait_for(lambda items: any(i.payload.startswith("handover!") for i in items), 5), inbox.items
    # r2's bridge gets r2's own hand-overs, never r1's.
    s["bridge2"].declare_subscriber(keys.handover("r2"), by_other_bridge)
    deliver_through_bus(c["service"], keys.handover("r2"), by_other_bridge, "other")
    assert {i.key for i in by_other_bridge.items} == {keys.handover("r2")}


def test_d_no_bridge_and_no_watcher_may_hand_a_robot_over(acl_sessions, acl_configs) -> None:
    """A forged Handover would make r1's bridge obey another service: only a service may publish one,
    neither another robot's bridge, nor r1's own, nor a watcher."""
    s, c = acl_sessions, acl_configs
    by_service, by_bridge = Inbox(), Inbox()
    s["service"].declare_subscriber(keys.handover("*"), by_service)
    s["bridge"].declare_subscriber(keys.handover("r1"), by_bridge)
    denied_then_allowed(
        by_bridge,
        denied=[
            (c["bridge2"], keys.handover("r1")),
            (c["bridge"], keys.handover("r1")),
            (c["watch"], keys.handover("r1")),
            (c["bridge2"], keys.handover("r2")),
        ],
        allowed=(c["service"], keys.handover("r1")),
        tag="owner",
    )
    assert not [p for p in by_service.payloads() if p.startswith("denied-")]


def test_d_a_sharing_service_reads_every_robots_beliefs(acl_sessions, acl_configs) -> None:
    s, c = acl_sessions, acl_configs
    beliefs = Inbox()
    s["service"].declare_subscriber("pepper/*/state/belief", beliefs)  # where a take-over resumes
    deliver_through_bus(c["service"], "pepper/r1/state/belief", beliefs, "belief")


def test_d_bridges_see_the_services_own_token(acl_sessions) -> None:
    s = acl_sessions
    seen = Inbox()
    s["bridge"].liveliness().declare_subscriber("pepper/@service/*", seen, history=True)
    token = s["service"].liveliness().declare_token("pepper/@service/0123abcd")
    forged = s["bridge2"].liveliness().declare_token("pepper/@service/forged")  # a bridge is no service
    try:
        assert seen.wait_for(lambda items: any(i.key == "pepper/@service/0123abcd" for i in items), 10), seen.items
        time.sleep(MARGIN)
        assert {i.key for i in seen.items} == {"pepper/@service/0123abcd"}
    finally:
        token.undeclare()
        forged.undeclare()
