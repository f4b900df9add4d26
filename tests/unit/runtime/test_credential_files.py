"""Certificate, key and password files a zenoh configuration names: one that cannot be read is named as such.

zenoh itself only fails to connect, which reads as wrong credentials.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import zenoh

from pepper_pomdp.errors import ConfigError
from pepper_pomdp.runtime.zenoh_config import check_credential_files


def _config(**settings: str) -> zenoh.Config:
    config = zenoh.Config()
    for key, value in settings.items():
        config.insert_json5(key.replace("__", "/"), json.dumps(value))
    return config


def test_a_missing_key_file_is_named(tmp_path: Path) -> None:
    missing = tmp_path / "client.key"
    config = _config(transport__link__tls__connect_private_key=str(missing))
    with pytest.raises(ConfigError) as caught:
        check_credential_files(config)
    assert str(caught.value) == (
        f"transport/link/tls/connect_private_key: the TLS client private key {missing} does not exist"
    )


def test_a_directory_given_as_a_certificate_is_named(tmp_path: Path) -> None:
    config = _config(transport__link__tls__root_ca_certificate=str(tmp_path))
    with pytest.raises(ConfigError, match="the TLS root CA certificate .* is a directory, not a file"):
        check_credential_files(config)


def test_a_file_named_in_an_endpoint_is_checked_too(tmp_path: Path) -> None:
    config = zenoh.Config()
    config.insert_json5("connect/endpoints", json.dumps([f"tls/127.0.0.1:7447#root_ca_certificate={tmp_path}/ca.pem"]))
    with pytest.raises(ConfigError, match="root_ca_certificate: the TLS root CA certificate .*ca.pem does not exist"):
        check_credential_files(config)


def test_readable_files_pass(tmp_path: Path) -> None:
    key = tmp_path / "key.pem"
    key.write_text("-----BEGIN PRIVATE KEY-----\n")
    words = tmp_path / "users.txt"
    words.write_text("user:password\n")
    check_credential_files(
        _config(transport__link__tls__listen_private_key=str(key), transport__auth__usrpwd__dictionary_file=str(words))
    )
    check_credential_files(zenoh.Config())  # nothing named, nothing to check
