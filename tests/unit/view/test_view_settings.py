"""The view's settings: where it listens, who may see it, where it reaches the bus."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from pepper_pomdp.errors import ConfigError
from pepper_pomdp.runtime.zenoh_config import zenoh_config
from pepper_pomdp.view import beside, load_credentials, parse_listen
from pepper_pomdp.view.server import is_loopback


@pytest.mark.parametrize(
    "text, expected",
    [
        ("127.0.0.1:8470", ("127.0.0.1", 8470)),
        ("0.0.0.0:80", ("0.0.0.0", 80)),
        ("[::1]:9000", ("::1", 9000)),
        ("9000", ("127.0.0.1", 9000)),
        (":0", ("127.0.0.1", 0)),
    ],
)
def test_listen_addresses(text: str, expected: tuple[str, int]) -> None:
    assert parse_listen(text) == expected


@pytest.mark.parametrize("text, message", [("localhost:http", "expected HOST:PORT"), ("1.2.3.4:70000", "not between")])
def test_bad_listen_addresses_say_what_is_wrong(text: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        parse_listen(text)


def test_loopback_is_told_apart() -> None:
    assert is_loopback("127.0.0.1") and is_loopback("::1") and is_loopback("localhost") and is_loopback("127.5.0.1")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.4") and not is_loopback("robot.local")


def test_credentials_are_read_as_zenohs_usrpwd_dictionary(tmp_path: Path) -> None:
    good = tmp_path / "users.txt"
    good.write_text("operator:s3cret\nresearcher:pa:ss\n\n")
    assert load_credentials(str(good)) == {"operator": "s3cret", "researcher": "pa:ss"}
    bad = tmp_path / "bad.txt"
    bad.write_text("operator:s3cret\njust-a-name\n")
    with pytest.raises(ConfigError, match=r"bad.txt:2: expected user:password"):
        load_credentials(str(bad))
    with pytest.raises(ConfigError, match="cannot read"):
        load_credentials(str(tmp_path / "missing.txt"))


def test_the_view_beside_the_service_connects_where_the_service_listens() -> None:
    service = zenoh_config("listen")
    service.insert_json5("listen/endpoints", '["tcp/0.0.0.0:7999", "tcp/127.0.0.1:0", "tcp/[::]:7998"]')
    service.insert_json5("connect/endpoints", '["tcp/10.0.0.5:7447"]')
    service.insert_json5("transport/auth/usrpwd/user", '"service"')
    service.insert_json5("transport/auth/usrpwd/password", '"pw"')
    config = beside(service)
    assert json.loads(config.get_json("connect/endpoints")) == [
        "tcp/127.0.0.1:7999",
        "tcp/[::1]:7998",
        "tcp/10.0.0.5:7447",
    ]
    assert json.loads(config.get_json("listen/endpoints")) == []
    assert json.loads(config.get_json("transport/auth/usrpwd/user")) == "service"  # the same credentials on the bus
