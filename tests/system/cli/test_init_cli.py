"""``pepper-pomdp init``: every kind of file it writes loads, as written, with the loader that reads it.

The secured topologies' dialogue itself runs in test_router_cli.py; here each
file is loaded (the service's and the bridge's loaders, zenoh's, the robot
side's settings) and what it names exists, with the passwords and
certificates that belong together.
"""

from __future__ import annotations

import json
import shutil
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from pepper_pomdp.bridge_naoqi.config import load_bridge_config
from pepper_pomdp.bridge_naoqi.robot.config import RobotConfig
from pepper_pomdp.cli import main
from pepper_pomdp.config import load_config
from pepper_pomdp.runtime.zenoh_config import check_credential_files, zenoh_config
from tests.support.processes import Process
from tests.support.zenoh_router_proc import free_port

zenoh = pytest.importorskip("zenoh")

pytestmark = pytest.mark.timeout(60)


def _json(config: object, key: str) -> object:
    return json.loads(config.get_json(key))  # type: ignore[attr-defined]


def test_service_for_one_machine_loads_and_serves(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "service.toml"
    assert main(["init", "service", "-o", str(path)]) == 0
    assert "#" in path.read_text()  # commented
    config = load_config(path)
    assert config.robots == ["*"] and config.model == "paper"
    zconf = zenoh_config("listen", config.zenoh)
    assert _json(zconf, "mode") == "peer"
    assert _json(zconf, "listen/endpoints") == ["tcp/127.0.0.1:7447"]
    # The service runs with it (on a free port here, for tests that run beside this one).
    service = Process(
        [
            sys.executable,
            "-m",
            "pepper_pomdp",
            "serve",
            "--config",
            str(path),
            "--listen",
            f"tcp/127.0.0.1:{free_port()}",
        ],
        ready="service ready",
    )
    service.stop()


def test_service_and_bridge_through_a_named_router(tmp_path: Path) -> None:
    service, bridge = tmp_path / "service.toml", tmp_path / "bridge.toml"
    assert main(["init", "service", "-o", str(service), "--router", "192.0.2.10"]) == 0
    assert (
        main(
            [
                "init",
                "bridge",
                "-o",
                str(bridge),
                "--router",
                "router.lan:7448",
                "--robot",
                "r7",
                "--robot-url",
                "tcp://192.0.2.20:9559",
            ]
        )
        == 0
    )
    zconf = zenoh_config("listen", load_config(service).zenoh)
    assert _json(zconf, "mode") == "client"
    assert _json(zconf, "connect/endpoints") == ["tcp/192.0.2.10:7447"]
    loaded = load_bridge_config(bridge)
    assert (loaded.robot, loaded.robot_url) == ("r7", "tcp://192.0.2.20:9559")
    zconf = zenoh_config("connect", loaded.zenoh)
    assert _json(zconf, "mode") == "client"
    assert _json(zconf, "connect/endpoints") == ["tcp/router.lan:7448"]


def test_bridge_for_one_machine_loads(tmp_path: Path) -> None:
    path = tmp_path / "bridge.toml"
    assert main(["init", "bridge", "-o", str(path)]) == 0
    loaded = load_bridge_config(path)
    assert loaded.robot == "r1"
    assert _json(zenoh_config("connect", loaded.zenoh), "connect/endpoints") == ["tcp/127.0.0.1:7447"]


def test_robot_side_settings_load(tmp_path: Path) -> None:
    path = tmp_path / "robot.json"
    assert main(["init", "robot", "-o", str(path), "--url", "tcp://127.0.0.1:9559"]) == 0
    config = RobotConfig(**json.loads(path.read_text()))
    assert config.url == "tcp://127.0.0.1:9559"
    # The robot side itself reads it: its --config, as the robot runs it.
    from pepper_pomdp.bridge_naoqi.robot.__main__ import build_config, parse_args

    assert build_config(parse_args(["--config", str(path)])).url == "tcp://127.0.0.1:9559"


def test_existing_files_are_kept_unless_forced(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "service.toml"
    path.write_text("# mine\n")
    assert main(["init", "service", "-o", str(path)]) == 1
    assert "exists" in capsys.readouterr().err
    assert path.read_text() == "# mine\n"
    assert main(["init", "service", "-o", str(path), "--force"]) == 0
    load_config(path)
    assert main(["init", "bridge", "-o", "-"]) == 0
    assert 'robot = "r1"' in capsys.readouterr().out


def _secured(tmp_path: Path, *args: str) -> Path:
    folder = tmp_path / "secured"
    assert main(["init", "secured", str(folder), *args]) == 0
    return folder


def _check_clients(folder: Path, robots: list[str]) -> None:
    """The service's and each bridge's files load, name a zenoh file beside them that exists, and
    every certificate, key or password file those name can be read."""
    service = load_config(folder / "service.toml")
    assert service.zenoh.config == str(folder / "service-zenoh.json5")
    configs = [zenoh_config("listen", service.zenoh)]
    for robot in robots:
        bridge = load_bridge_config(folder / f"bridge-{robot}.toml")
        assert bridge.robot == robot and bridge.zenoh.config == str(folder / f"bridge-{robot}-zenoh.json5")
        configs.append(zenoh_config("connect", bridge.zenoh))
    configs.append(zenoh.Config.from_file(str(folder / "watch-zenoh.json5")))
    for config in configs:
        assert _json(config, "mode") == "client"
        check_credential_files(config)
    router = zenoh.Config.from_file(str(folder / "router.json5"))
    assert _json(router, "mode") == "router"
    check_credential_files(router)


def test_secured_with_passwords(tmp_path: Path) -> None:
    folder = _secured(tmp_path, "--auth", "acl", "--robots", "r1", "r3", "--port", "7500")
    _check_clients(folder, ["r1", "r3"])
    passwords = dict(line.split(":", 1) for line in (folder / "credentials.txt").read_text().splitlines())
    assert set(passwords) == {"pepper-service", "pepper-watch", "pepper-bridge-r1", "pepper-bridge-r3"}
    assert len(set(passwords.values())) == 4 and all(len(p) >= 32 for p in passwords.values())
    for name, user in (("service", "pepper-service"), ("bridge-r3", "pepper-bridge-r3"), ("watch", "pepper-watch")):
        config = zenoh.Config.from_file(str(folder / f"{name}-zenoh.json5"))
        assert _json(config, "transport/auth/usrpwd/user") == user
        assert _json(config, "transport/auth/usrpwd/password") == passwords[user]
        assert _json(config, "connect/endpoints") == ["tcp/127.0.0.1:7500"]
        # Files holding a password are the owner's only.
        assert stat.S_IMODE((folder / f"{name}-zenoh.json5").stat().st_mode) == 0o600
    assert stat.S_IMODE((folder / "credentials.txt").stat().st_mode) == 0o600
    router = zenoh.Config.from_file(str(folder / "router.json5"))
    assert _json(router, "listen/endpoints") == ["tcp/127.0.0.1:7500"]  # one machine: loopback only
    assert _json(router, "transport/auth/usrpwd/dictionary_file") == str(folder.resolve() / "credentials.txt")
    rules = {rule["id"] for rule in _json(router, "access_control/rules")}  # type: ignore[attr-defined]
    assert {"r1-publish", "r3-publish", "r3-catalogue-receive"} <= rules and "r2-publish" not in rules
    subjects = {s["id"] for s in _json(router, "access_control/subjects")}  # type: ignore[attr-defined]
    assert subjects == {"service", "bridge-r1", "bridge-r3", "watchers"}


@pytest.mark.skipif(shutil.which("openssl") is None, reason="openssl makes the test certificates")
def test_secured_with_certificates_for_named_hosts(tmp_path: Path) -> None:
    prefix = "/etc/pepper-pomdp/secured"
    folder = _secured(tmp_path, "--auth", "mtls", "--router-host", "192.0.2.10", "--prefix", prefix)
    for name in (
        "ca.pem",
        "router.pem",
        "router.key",
        "pepper-service.pem",
        "pepper-bridge-r1.key",
        "pepper-watch.pem",
    ):
        assert (folder / "tls" / name).is_file(), name
    router = zenoh.Config.from_file(str(folder / "router.json5"))
    # For other hosts the router listens on every interface; the paths are where the files will be.
    assert _json(router, "listen/endpoints") == ["tls/0.0.0.0:7447"]
    assert _json(router, "transport/link/tls/listen_private_key") == f"{prefix}/tls/router.key"
    service = zenoh.Config.from_file(str(folder / "service-zenoh.json5"))
    assert _json(service, "connect/endpoints") == ["tls/192.0.2.10:7447"]
    assert _json(service, "transport/link/tls/connect_private_key") == f"{prefix}/tls/pepper-service.key"
    bridge = zenoh.Config.from_file(str(folder / "bridge-r1-zenoh.json5"))
    assert _json(bridge, "transport/link/tls/connect_certificate") == f"{prefix}/tls/pepper-bridge-r1.pem"
    # The clients check the router's name: the certificate names the host given.
    text = subprocess.run(
        ["openssl", "x509", "-in", str(folder / "tls" / "router.pem"), "-noout", "-text"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert "IP Address:192.0.2.10" in text


@pytest.mark.skipif(shutil.which("openssl") is None, reason="openssl makes the test certificates")
def test_secured_with_certificates_on_one_machine_needs_no_edit(tmp_path: Path) -> None:
    folder = _secured(tmp_path, "--auth", "mtls")
    _check_clients(folder, ["r1"])
    service = zenoh.Config.from_file(str(folder / "service-zenoh.json5"))
    key = _json(service, "transport/link/tls/connect_private_key")
    assert key == str(folder.resolve() / "tls" / "pepper-service.key")  # not /run/credentials/...


def test_secured_without_openssl_says_so(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setenv("PATH", str(tmp_path / "nothing"))
    assert main(["init", "secured", str(tmp_path / "s"), "--auth", "mtls"]) == 1
    err = capsys.readouterr().err
    assert "openssl is not installed" in err and len(err.strip().splitlines()) == 1
