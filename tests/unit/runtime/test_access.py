"""Who may read the view and the metrics: exposure beyond loopback, credentials, and wrong ones limited."""

from __future__ import annotations

import base64

import pytest

from pepper_pomdp.errors import ConfigError
from pepper_pomdp.runtime.access import Gate, check_exposure


def basic(user: str, password: str) -> str:
    return "Basic " + base64.b64encode(f"{user}:{password}".encode()).decode()


class Clock:
    def __init__(self) -> None:
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now


def test_beyond_loopback_without_credentials_is_refused_unless_allowed_open() -> None:
    for host in ("127.0.0.1", "::1", "localhost"):
        check_exposure(
            "--view-listen",
            f"{host}:1",
            host,
            credentials=None,
            credentials_flag="--view-credentials",
            allow_open=False,
        )
    with pytest.raises(
        ConfigError,
        match=r"--metrics-listen 0.0.0.0:9464 is beyond loopback .* "
        r"give --metrics-credentials FILE .* --allow-open",
    ):
        check_exposure(
            "--metrics-listen",
            "0.0.0.0:9464",
            "0.0.0.0",
            credentials=None,
            credentials_flag="--metrics-credentials",
            allow_open=False,
        )
    check_exposure(
        "--view-listen", "0.0.0.0:1", "0.0.0.0", credentials={"a": "b"}, credentials_flag="x", allow_open=False
    )
    check_exposure("--view-listen", "0.0.0.0:1", "0.0.0.0", credentials=None, credentials_flag="x", allow_open=True)


def test_the_right_credentials_pass_and_wrong_or_missing_ones_do_not() -> None:
    gate = Gate({"operator": "s3cret"})
    assert gate.check(basic("operator", "s3cret"), "10.0.0.1") == ("ok", 0.0)
    for header in (
        None,
        "",
        basic("operator", "wrong"),
        basic("nobody", "s3cret"),
        "Bearer x",
        "Basic !!!",
        "Basic " + "A" * 10_000,
    ):
        assert gate.check(header, "10.0.0.2")[0] == "unauthorised", header


def test_wrong_credentials_from_one_address_are_limited_with_a_doubling_delay() -> None:
    clock = Clock()
    gate = Gate({"operator": "s3cret"}, allowed=5, first_delay=1.0, max_delay=300.0, clock=clock)
    wrong = basic("operator", "guess")
    verdicts = [gate.check(wrong, "10.0.0.9")[0] for _ in range(300)]  # a burst: 300 guesses at once
    assert verdicts[:5] == ["unauthorised"] * 5 and set(verdicts[5:]) == {"too_many"}
    # Not even the right password is looked at while the address waits.
    assert gate.check(basic("operator", "s3cret"), "10.0.0.9")[0] == "too_many"
    assert gate.check(basic("operator", "s3cret"), "10.0.0.10")[0] == "ok"  # another address is not held up
    delays = []
    for _ in range(4):
        verdict, wait = gate.check(wrong, "10.0.0.9")
        assert verdict == "too_many"
        clock.now += wait
        assert gate.check(wrong, "10.0.0.9")[0] == "unauthorised"
        delays.append(gate.check(wrong, "10.0.0.9")[1])
    assert delays == pytest.approx([2.0, 4.0, 8.0, 16.0])
    clock.now += 16.0
    assert gate.check(basic("operator", "s3cret"), "10.0.0.9")[0] == "ok"  # and the count starts afresh
    assert gate.check(wrong, "10.0.0.9")[0] == "unauthorised"
    assert gate.refused["too_many"] >= 295


def test_an_ipv6_client_is_counted_by_its_prefix_and_the_addresses_remembered_are_bounded() -> None:
    gate = Gate({"operator": "s3cret"}, allowed=2, max_clients=100)
    wrong = basic("operator", "guess")
    gate.check(wrong, "2001:db8::1")
    gate.check(wrong, "2001:db8::2")
    assert gate.check(wrong, "2001:db8::3")[0] == "too_many"  # the same /64
    for n in range(1000):
        gate.check(wrong, f"10.1.{n // 256}.{n % 256}")
    assert len(gate._clients) == 100
