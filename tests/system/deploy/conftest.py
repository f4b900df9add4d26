"""The ACL router (router-acl.json5 as shipped, on a free loopback port) and its clients, for the access-control tests."""

from __future__ import annotations

import shutil
from collections.abc import Iterator
from contextlib import ExitStack

import pytest

from tests.support.zenoh_router_proc import ZenohProcess, free_port, json5_str
from tests.system.deploy.acl_support import CREDENTIALS, acl_client


@pytest.fixture(scope="module")
def acl_router(tmp_path_factory: pytest.TempPathFactory) -> Iterator[int]:
    """A router running router-acl.json5, with the example credentials as its dictionary; its port."""
    directory = tmp_path_factory.mktemp("acl")
    dictionary = directory / "credentials.txt"
    shutil.copyfile(CREDENTIALS, dictionary)
    dictionary.chmod(0o600)
    port = free_port()
    overrides = {
        "listen/endpoints": f'["tcp/127.0.0.1:{port}"]',
        "transport/auth/usrpwd/dictionary_file": json5_str(str(dictionary)),
    }
    with ZenohProcess("router-acl.json5", overrides):
        yield port


@pytest.fixture
def acl_configs(acl_router: int) -> dict[str, object]:
    """Client configs of the service, bridge (r1), bridge2 (r2's user) and a watcher."""
    port = acl_router
    return {
        "service": acl_client(port, "service-client-acl.json5"),
        "bridge": acl_client(port, "bridge-client-acl.json5"),
        "bridge2": acl_client(port, "bridge-client-acl.json5", "pepper-bridge-r2"),
        "watch": acl_client(port, "bridge-client-acl.json5", "pepper-watch"),
    }


@pytest.fixture
def acl_sessions(acl_configs: dict[str, object]) -> Iterator[dict[str, object]]:
    """service, bridge (r1), bridge2 (r2's user) and watch sessions, all authenticated."""
    zenoh = pytest.importorskip("zenoh")
    with ExitStack() as stack:
        yield {name: stack.enter_context(zenoh.open(config)) for name, config in acl_configs.items()}
