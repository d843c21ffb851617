"""The CLI's help text renders as written: rich turns `:name:` into an emoji (`:train:` became a
tram), so no command or option help may hold one."""

import importlib
import re
from pathlib import Path

import typer

from wizard_core.cli import app

EMOJI_CODE = re.compile(r":[a-z0-9_+\-]+:")


def _texts(cmd, path: str):
    """(path, text) of a command's help, its options' and its subcommands'."""
    yield path, cmd.help or ""
    for p in cmd.params:
        yield f"{path} {p.name}", getattr(p, "help", None) or ""
    for name, sub in getattr(cmd, "commands", {}).items():
        yield from _texts(sub, f"{path} {name}")


def test_no_help_text_holds_an_emoji_code():
    texts = list(_texts(typer.main.get_command(app), "wizard"))
    for f in sorted((Path(__file__).parents[1] / "stages").glob("*.py")):
        mod = importlib.import_module(f"stages.{f.stem}")
        if isinstance(getattr(mod, "app", None), typer.Typer):
            texts += list(_texts(typer.main.get_command(mod.app), f"stages/{f.name}"))
    assert any(path.startswith("stages/experts.py") for path, _ in texts)
    assert any(path == "wizard cv oracle" for path, _ in texts)  # the walk reaches the options
    bad = [(path, m.group()) for path, text in texts for m in EMOJI_CODE.finditer(text)]
    assert not bad, f"help text that rich would render as emoji: {bad}"
