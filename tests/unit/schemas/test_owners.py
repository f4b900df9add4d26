"""Who serves a robot while services come and go: ``schemas.ownership.Owners``, the rule services and bridges share."""

from __future__ import annotations

from pepper_pomdp.schemas.ownership import ALONE_GRACE, HANDOVER_WAIT, LEFT_GRACE, Owners, owner

A, B, C = "a" * 32, "b" * 32, "c" * 32
ROBOTS = [f"r{i}" for i in range(40)]


def with_members(*members: str, now: float = 0.0, **kw: object) -> Owners:
    owners = Owners(**kw)  # type: ignore[arg-type]
    for m in members:
        owners.token(m, "shared", True, now)
    return owners


def test_without_a_change_the_owner_is_rendezvous_hashing_over_the_members() -> None:
    owners = with_members(A, B, now=-100.0)
    assert all(owners.owner(r, 0.0) == owner(r, (A, B)) for r in ROBOTS)
    assert not any(owners.handing_over(r, 0.0) for r in ROBOTS)


def test_a_robot_moving_to_a_new_service_stays_with_the_old_one_until_its_handover() -> None:
    owners = with_members(A, now=-100.0)
    moving = [r for r in ROBOTS if owner(r, (A, B)) == B]
    staying = [r for r in ROBOTS if owner(r, (A, B)) == A]
    assert moving and staying
    assert owners.token(B, "shared", True, 10.0)
    assert all(owners.owner(r, 10.5) == A and owners.handing_over(r, 10.5) for r in moving)
    assert all(owners.owner(r, 10.5) == A and not owners.handing_over(r, 10.5) for r in staying)
    owners.handed_over(moving[0], A, B)
    assert owners.owner(moving[0], 10.6) == B and owners.owner(moving[1], 10.6) == A
    # one that does not serve it cannot give it away
    owners.handed_over(moving[1], C, B)
    assert owners.owner(moving[1], 10.6) == A
    # nobody waits for ever: a service that hangs hands nothing over
    assert owners.owner(moving[1], 10.0 + HANDOVER_WAIT) == B


def test_a_service_that_dies_has_its_robots_at_once_with_the_others() -> None:
    owners = with_members(A, B, now=-100.0)
    theirs = [r for r in ROBOTS if owner(r, (A, B)) == B]
    owners.token(B, "shared", False, 5.0)
    assert all(owners.owner(r, 5.0) == A for r in theirs)


def test_a_service_leaving_keeps_its_robots_until_it_hands_them_over_and_never_comes_back() -> None:
    owners = with_members(A, B, now=-100.0)
    theirs = [r for r in ROBOTS if owner(r, (A, B)) == B]
    owners.token(B, "leaving", True, 5.0)
    assert owners.members == {A}
    assert all(owners.owner(r, 5.1) == B and owners.next_owner(r) == A for r in theirs)
    owners.handed_over(theirs[0], B, A)
    assert owners.owner(theirs[0], 5.2) == A
    # its session closing drops the leaving token before the sharing one: it stays out
    assert not owners.token(B, "leaving", False, 5.3)
    assert owners.members == {A}
    owners.token(B, "shared", False, 5.4)
    # gone: the robots it did not hand over stay with it a moment (its hand-overs may come later)
    assert owners.owner(theirs[1], 5.4) == B and owners.owner(theirs[0], 5.4) == A
    assert all(owners.owner(r, 5.4 + LEFT_GRACE) == A for r in theirs)


def test_a_bridge_learns_who_serves_its_robot_from_what_it_obeys() -> None:
    """Tokens found on starting come one at a time: for a bridge they are no change of hands."""
    robot = next(r for r in ROBOTS if owner(r, (A, B)) == B and owner(r, (A, B, C)) == C)
    bridge = with_members(A, B, now=0.0, assume_before=False)
    assert bridge.owner(robot, 0.1) == B  # not A, the owner before B's token came
    bridge.serving(robot, B)
    bridge.token(C, "shared", True, 1.0)
    assert bridge.owner(robot, 1.1) == B  # B finishes its turn
    bridge.handed_over(robot, B, C)
    assert bridge.owner(robot, 1.2) == C


def test_a_bridge_that_found_the_members_keeps_its_robot_with_their_service_across_a_change() -> None:
    """A bridge that asked on starting who shares (``found``) needs no command to know who serves
    its robot: when another service joins, the robot stays with the one serving it until that one
    hands it over, as the services have it. Its first command after the change is obeyed."""
    robot = next(r for r in ROBOTS if owner(r, (A,)) == A and owner(r, (A, B)) == B)
    bridge = Owners(assume_before=False, left_grace=0.0)
    bridge.found([A])
    assert not bridge.token(A, "shared", True, 0.1)  # the token found, arriving afterwards: no change
    assert bridge.owner(robot, 0.2) == A
    assert bridge.token(B, "shared", True, 1.0)
    assert bridge.owner(robot, 1.1) == A  # not B: A has not handed it over
    bridge.handed_over(robot, A, B)
    assert bridge.owner(robot, 1.2) == B
    # Found together, two members are no change either: neither is guessed the other's predecessor.
    both = Owners(assume_before=False, left_grace=0.0)
    both.found([A, B], leaving=[C])
    assert both.members == {A, B} and all(both.owner(r, 0.0) == owner(r, (A, B)) for r in ROBOTS)


def test_a_service_never_guesses_itself_the_owner_of_a_robot_it_was_never_handed() -> None:
    """B joined beside A, then C beside both, before A handed B anything: the robot B would have had
    among A and B is still A's, and A's hand-over of it to C is heeded."""
    owners = with_members(A, now=-100.0)
    owners.me = B
    owners.token(B, "shared", True, 0.0)
    robot = next(r for r in ROBOTS if owner(r, (A, B)) == B and owner(r, (A, B, C)) == C)
    owners.token(C, "shared", True, 1.0)
    assert owners.owner(robot, 1.5) == A  # not B: it never served it
    owners.handed_over(robot, A, C)
    assert owners.owner(robot, 1.6) == C
    # without ``me`` (a guess on paper), the hand-over from A was refused
    blind = with_members(A, now=-100.0)
    blind.token(B, "shared", True, 0.0)
    blind.token(C, "shared", True, 1.0)
    blind.handed_over(robot, A, C)
    assert blind.owner(robot, 1.6) == B


def test_a_robot_stays_a_moment_with_a_service_that_left_cleanly_its_handover_on_the_way() -> None:
    owners = with_members(A, B, now=-100.0)
    mine = next(r for r in ROBOTS if owner(r, (A, B)) == A)
    owners.serving(mine, A)
    owners.token(A, "leaving", True, 10.0)
    assert owners.owner(mine, 10.1) == A  # finishing its turn
    owners.token(A, "shared", False, 10.2)  # its session closed
    assert owners.owner(mine, 10.2) == A and owners.deadline() == 10.2 + LEFT_GRACE
    assert owners.owner(mine, 10.2 + LEFT_GRACE) == B
    owners.forget_left(10.2 + LEFT_GRACE)
    assert owners.deadline() == 10.0 + HANDOVER_WAIT
    # one that died (no leaving token) is not waited for; nor, for a bridge, one that left
    died = with_members(A, B, now=-100.0)
    died.serving(mine, A)
    died.token(A, "shared", False, 10.2)
    assert died.owner(mine, 10.2) == B
    bridge = with_members(A, B, now=-100.0, assume_before=False, left_grace=0.0)
    bridge.serving(mine, A)
    bridge.token(A, "leaving", True, 10.0)
    bridge.token(A, "shared", False, 10.2)
    assert bridge.owner(mine, 10.2) == B


def test_a_handover_to_a_service_whose_token_has_not_come_yet_gives_it_the_robot() -> None:
    """The Handover and the newcomer's token come by different ways: a bridge that has the first
    obeys the newcomer at once, for ``wait`` seconds at most if the token never comes."""
    robot = ROBOTS[0]
    bridge = with_members(A, now=0.0, assume_before=False, left_grace=0.0)
    bridge.serving(robot, A)
    bridge.handed_over(robot, A, B, 1.0)  # B's token not seen yet
    assert bridge.owner(robot, 1.0) == B
    assert bridge.owner(robot, 1.0 + HANDOVER_WAIT) == A  # it never came: the rule's owner again
    bridge.token(B, "shared", True, 1.2)  # then it comes: B serves it as any member it was handed to
    assert bridge.owner(robot, 1.3) == B
    # without the time of the hand-over, as before: the rule's owner among the services seen
    blind = with_members(A, now=0.0, assume_before=False, left_grace=0.0)
    blind.serving(robot, A)
    blind.handed_over(robot, A, B)
    assert blind.owner(robot, 1.0) == A


def test_a_joining_service_gets_the_robots_of_those_it_joined_once_they_are_all_gone() -> None:
    """B joins beside A and C: a robot it was told nothing of is someone else's until its joining
    wait is over. Once every service it joined beside is gone and no other shares, nobody can be
    serving it: B's, a moment later (another newcomer's token may be on its way)."""
    owners = Owners()
    owners.me = B
    for m in (A, C, B):
        owners.token(m, "shared", True, 0.0)
    owners.joining(0.0, (A, C))
    assert all(owners.owner(r, 0.5) is None for r in ROBOTS)
    owners.token(A, "shared", False, 0.6)  # killed: C may still serve any of them
    assert all(owners.owner(r, 0.7) is None for r in ROBOTS)
    owners.token(C, "shared", False, 0.8)  # the last other one gone
    assert all(owners.owner(r, 0.8 + ALONE_GRACE / 2) is None for r in ROBOTS)
    assert owners.deadline() == 0.8 + ALONE_GRACE
    assert all(owners.owner(r, 0.8 + ALONE_GRACE) == B for r in ROBOTS)


def test_a_joining_service_that_does_not_know_whom_it_joined_waits_it_all_out() -> None:
    """The query for the members went unanswered: B's own token is all it knows of, and a robot it
    was told nothing of may be anyone's until the wait is over; a newcomer's token ends being alone."""
    unknown = Owners()
    unknown.me = B
    unknown.token(B, "shared", True, 0.0)
    unknown.joining(0.0, None)
    assert all(unknown.owner(r, 1.0) is None for r in ROBOTS)
    assert all(unknown.owner(r, HANDOVER_WAIT) == B for r in ROBOTS)
    owners = Owners()
    owners.me = B
    for m in (A, B):
        owners.token(m, "shared", True, 0.0)
    owners.joining(0.0, (A,))
    owners.token(A, "shared", False, 0.5)
    owners.token(C, "shared", True, 0.6)  # another newcomer, started with B
    assert all(owners.owner(r, 0.5 + ALONE_GRACE) is None for r in ROBOTS)


def test_a_handover_to_a_service_whose_token_went_is_void() -> None:
    """B saw A's sharing token late, after A had stopped, and handed it a robot: a bridge that
    has seen A's token go does not wait for A (a zenoh id never comes back), it obeys the next
    owner at once, the one that handed the robot over and takes it back."""
    robot = next(r for r in ROBOTS if owner(r, (A, B)) == A)
    bridge = Owners(assume_before=False, left_grace=0.0)
    bridge.found([B])
    bridge.serving(robot, B)  # it obeyed B
    bridge.token(A, "shared", True, 1.0)
    bridge.token(A, "leaving", True, 1.01)
    bridge.token(A, "shared", False, 1.02)
    bridge.handed_over(robot, B, A, 1.05)
    assert bridge.owner(robot, 1.06) == B


def test_a_robot_adopted_from_a_dead_service_stays_with_its_adopter_when_another_joins() -> None:
    """A dies; B adopts the robot and has not commanded it yet when C joins and the rule gives the
    robot to C: it stays with B, finishing its turn, until B hands it over. It used to stay with A,
    which no longer exists, and so go to C at once while B still served it."""
    robot = next(r for r in ROBOTS if owner(r, (A, B)) == A and owner(r, (B, C)) == C)
    bridge = Owners(assume_before=False, left_grace=0.0)
    bridge.found([A, B])
    bridge.serving(robot, A)  # it obeyed A
    bridge.token(A, "shared", False, 1.0)
    assert bridge.owner(robot, 1.1) == B
    bridge.token(C, "shared", True, 2.0)
    assert bridge.owner(robot, 2.1) == B
    bridge.handed_over(robot, B, C, 2.5)
    assert bridge.owner(robot, 2.6) == C
