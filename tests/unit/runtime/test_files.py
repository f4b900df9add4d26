"""The project's file readers refuse what is not a sane file, in one line naming it, and never hang.

FIFOs, devices and directories are made for real (``os.mkfifo``, ``/dev/zero``,
``tmp_path``); the configurations are read with the service's and the
bridge's own loaders.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from pepper_pomdp.bridge_naoqi.config import load_bridge_config
from pepper_pomdp.config import load_config, parse_config
from pepper_pomdp.dialogue.evidence import check_against_model
from pepper_pomdp.errors import ConfigError, PepperPomdpError
from pepper_pomdp.files import DEFAULT_MAX_FILE_BYTES, MAX_FILE_BYTES_ENV, read_file
from pepper_pomdp.pomdp.io.model_file import load_model

pytestmark = pytest.mark.timeout(10)  # a reader that blocks on a FIFO fails here instead of hanging


def _refused(path: str | Path) -> str:
    with pytest.raises(ConfigError) as info:
        read_file(path, "configuration", ConfigError)
    message = str(info.value)
    assert "\n" not in message and message.startswith(f"{path}: ")
    return message


def test_a_fifo_is_refused_without_waiting_for_a_writer(tmp_path: Path) -> None:
    fifo = tmp_path / "service.toml"
    os.mkfifo(fifo)
    assert "it is a FIFO (named pipe), not a file" in _refused(fifo)


@pytest.mark.skipif(not Path("/dev/zero").exists(), reason="no /dev/zero here")
def test_a_device_is_refused() -> None:
    assert "it is a device, not a file" in _refused("/dev/zero")


def test_a_directory_is_refused(tmp_path: Path) -> None:
    assert "it is a directory" in _refused(tmp_path)


def test_a_missing_file_says_so(tmp_path: Path) -> None:
    assert "No such file or directory" in _refused(tmp_path / "nowhere.toml")


def test_a_file_over_the_cap_is_refused_and_the_cap_can_be_lifted(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    big = tmp_path / "big.toml"
    big.write_bytes(b"# padding\n" * 2000)  # 20,000 bytes
    monkeypatch.setenv(MAX_FILE_BYTES_ENV, "10000")
    message = _refused(big)
    assert "20000 bytes, more than the 10000 bytes allowed" in message and MAX_FILE_BYTES_ENV in message
    monkeypatch.setenv(MAX_FILE_BYTES_ENV, "20000")
    assert read_file(big, "configuration", ConfigError) == big.read_bytes()
    monkeypatch.delenv(MAX_FILE_BYTES_ENV)
    assert read_file(big, "configuration", ConfigError) == big.read_bytes()
    assert DEFAULT_MAX_FILE_BYTES >= 16 * 2**20  # far above any real configuration or model


def test_a_nonsense_cap_is_an_error(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    (tmp_path / "a.toml").write_text("")
    monkeypatch.setenv(MAX_FILE_BYTES_ENV, "lots")
    with pytest.raises(PepperPomdpError, match=MAX_FILE_BYTES_ENV):
        read_file(tmp_path / "a.toml", "configuration", ConfigError)


@pytest.mark.parametrize("opener, closer", [("[", "]"), ("{x = ", "}")], ids=["arrays", "inline-tables"])
def test_absurd_nesting_is_refused_in_one_line(tmp_path: Path, opener: str, closer: str) -> None:
    deep = tmp_path / "deep.toml"
    deep.write_text("robots = " + opener * 10_000 + "1" * (opener == "{x = ") + closer * 10_000 + "\n")
    for load in (load_config, load_bridge_config):
        with pytest.raises(ConfigError, match="nested too deeply") as info:
            load(deep)
        assert str(info.value).startswith(f"{deep}: ")


def test_relative_paths_are_read_from_the_configurations_folder(tmp_path: Path) -> None:
    folder = tmp_path / "etc"
    folder.mkdir()
    (folder / "service.toml").write_text(
        'model = "models/robot.toml"\npolicy = "policy.json"\n[zenoh]\nconfig = "zenoh/client.json5"\n'
    )
    config = load_config(folder / "service.toml")
    assert config.model == str(folder / "models" / "robot.toml")
    assert config.policy == str(folder / "policy.json")
    assert config.zenoh.config == str(folder / "zenoh" / "client.json5")
    (folder / "abs.toml").write_text('model = "paper"\npolicy = "/var/lib/pepper-pomdp/policy.json"\n')
    absolute = load_config(folder / "abs.toml")
    assert (absolute.model, absolute.policy) == ("paper", "/var/lib/pepper-pomdp/policy.json")


def test_a_misspelt_action_is_refused_with_the_models_actions() -> None:
    model = load_model("paper")
    config = parse_config('[actions.Gret]\nsay = "Hi."\n', "service.toml")
    with pytest.raises(ConfigError) as info:
        check_against_model(config, model)
    assert str(info.value).startswith("service.toml: actions.Gret: the model has no action 'Gret'")
    assert "Greet" in str(info.value) and "Speak to" in str(info.value)
    # Setting an action the model has is fine, and so are the shipped defaults.
    check_against_model(parse_config('[actions.Greet]\nsay = "Hi."\n', "service.toml"), model)


@pytest.mark.parametrize("robot", ["*", "**", "$*", "a/b", "r 1", "", "x" * 65])
def test_the_service_refuses_a_robot_list_that_is_not_robot_ids(robot: str) -> None:
    if robot == "*":
        assert parse_config('robots = ["*"]', "s.toml").robots == ["*"]  # any robot
        robot = "r*"
    with pytest.raises(ConfigError, match=r"^s\.toml: robots: .* is not a robot id"):
        parse_config(f"robots = [{robot!r}]".replace("'", '"'), "s.toml")


def test_the_service_refuses_an_empty_robot_list() -> None:
    with pytest.raises(ConfigError, match="robots: empty"):
        parse_config("robots = []", "s.toml")
