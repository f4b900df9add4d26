"""The distribution installs one import package, pepper_pomdp, laid out from the repository's folders."""

from __future__ import annotations

import sys

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

from tests.support.paths import REPO

PROJECT = tomllib.loads((REPO / "pyproject.toml").read_text())
SETUPTOOLS = PROJECT["tool"]["setuptools"]


def folder_of(package: str) -> str:
    """Where ``package`` lives in the repository, by the longest package-dir mapping."""
    mapping = SETUPTOOLS["package-dir"]
    best = max((name for name in mapping if package == name or package.startswith(name + ".")), key=len)
    rest = package[len(best) :].lstrip(".")
    return "/".join(part for part in (mapping[best], rest.replace(".", "/")) if part)


def test_every_folder_with_an_init_is_a_listed_package_and_nothing_else_is_installed() -> None:
    listed = set(SETUPTOOLS["packages"])
    assert all(name == "pepper_pomdp" or name.startswith("pepper_pomdp.") for name in listed)
    on_disk = set()
    for root in ("service", "schemas", "bridge_naoqi", "deploy"):
        for init in (REPO / root).rglob("__init__.py"):
            on_disk.add(str(init.parent.relative_to(REPO)))
    code = {folder_of(name) for name in listed if (REPO / folder_of(name) / "__init__.py").exists()}
    assert code == on_disk
    # The others are folders of data files (models, the page, scenarios, deploy files, .msg files).
    for name in listed:
        folder = REPO / folder_of(name)
        if str(folder.relative_to(REPO)) not in code:
            assert folder.is_dir() and not list(folder.glob("*.py")), name


def test_the_commands_and_their_plugins_point_into_pepper_pomdp() -> None:
    scripts = PROJECT["project"]["scripts"]
    plugins = PROJECT["project"]["entry-points"]["pepper_pomdp.commands"]
    assert set(plugins) == {"demo", "virtual-pepper"}
    for target in (*scripts.values(), *plugins.values()):
        module, _, function = target.partition(":")
        assert module.startswith("pepper_pomdp"), target
        folder = REPO / folder_of(module)
        path = folder / "__init__.py" if folder.is_dir() else folder.with_suffix(".py")
        assert f"def {function}(" in path.read_text(), target


def test_the_deploy_files_router_and_init_read_are_installed() -> None:
    """``pepper-pomdp router --config acl`` and ``init`` read deploy/ from the installed package:
    every zenoh configuration, example configuration, unit and the test-CA script is package data."""
    from fnmatch import fnmatch

    globs = SETUPTOOLS["package-data"]["pepper_pomdp.deploy"]
    deploy = REPO / "deploy"
    wanted = [
        p.relative_to(deploy).as_posix()
        for folder in ("zenoh", "config", "systemd")
        for p in (deploy / folder).rglob("*")
        if p.is_file()
    ] + ["make-test-ca.sh"]
    missing = [name for name in wanted if not any(fnmatch(name, g) for g in globs)]
    assert missing == []
    assert SETUPTOOLS["package-dir"]["pepper_pomdp.deploy"] == "deploy"
