"""The command line imports only the module of the subcommand it runs."""

from __future__ import annotations

import subprocess
import sys

from pepper_pomdp.cli import COMMAND_MODULES, _named_command, build_parser


def test_the_table_of_command_modules_is_what_the_modules_add() -> None:
    parser = build_parser()  # every module, as for --help
    sub = next(a for a in parser._actions if a.dest == "command")
    ours = {name for name in sub.choices if name not in ("demo", "virtual-pepper")}  # type: ignore[union-attr]
    assert ours == set(COMMAND_MODULES)
    for name, module in COMMAND_MODULES.items():
        only = build_parser([name])
        chosen = next(a for a in only._actions if a.dest == "command")
        assert name in chosen.choices, (name, module)  # type: ignore[operator]


def test_the_named_command_skips_global_options() -> None:
    assert _named_command(["--log-level", "debug", "serve", "--config", "x"]) == "serve"
    assert _named_command(["--log-format=json", "train"]) == "train"
    assert _named_command(["--help"]) is None


def test_serve_does_not_import_the_offline_tools_nor_the_bridge() -> None:
    code = (
        "import sys; from pepper_pomdp.cli import build_parser; build_parser(['serve', '--help'][:1]); "
        "print(sorted(m for m in sys.modules if m.startswith(('pepper_pomdp.cli.', 'pepper_pomdp.bridge_naoqi', 'tqdm'))))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    # serve's own module, and the view's flags it offers (--view-listen): nothing else.
    assert out.strip() == "['pepper_pomdp.cli.bus', 'pepper_pomdp.cli.view']"
