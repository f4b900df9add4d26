"""NAOqi 2.9's login: the robot side hands libqi a user and a password when configured."""

from __future__ import annotations

from pepper_pomdp.bridge_naoqi.robot.config import RobotConfig
from pepper_pomdp.bridge_naoqi.robot.link import NaoqiLink
from pepper_pomdp.bridge_naoqi.robot.session import AuthenticatorFactory
from tests.support.naoqi_robot import require_qi  # noqa: E402

qi = require_qi()


def test_the_authenticator_gives_libqi_the_login() -> None:
    authenticator = AuthenticatorFactory("nao", "secret").newAuthenticator()
    assert authenticator.initialAuthData() == {"user": "nao", "token": "secret"}


def test_the_password_is_not_shown() -> None:
    assert "secret" not in repr(RobotConfig(user="nao", password="secret"))


def test_a_login_is_harmless_with_a_robot_that_asks_for_none() -> None:
    # libqi's Python binding cannot serve a login-checking robot, so the 2.9
    # handshake itself is not exercised here; the client side must not break 2.5.
    from pepper_pomdp.bridge_naoqi.virtual.pepper import VirtualPepper

    with VirtualPepper("tcp://127.0.0.1:0") as pepper:
        link = NaoqiLink(url=pepper.url, user="nao", password="secret", vocabulary=[])
        try:
            link.start(lambda _obs: None)
            assert link.wait_state("connected", timeout=10)
        finally:
            link.close()
