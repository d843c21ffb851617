"""The umbrella `wizard` command: stage CLIs and user tools under one typer app."""

from __future__ import annotations

import os
from pathlib import Path

import typer
from rich.console import Console

os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TOKENIZERS_PARALLELISM", "false")

app = typer.Typer(no_args_is_help=True, add_completion=False, help="WIZARD: LoRA generation for pi0.5.")
console = Console()


@app.callback()
def _root() -> None:
    """WIZARD: generate task LoRA adapters for a frozen pi0.5 from a prompt and a demo video."""


@app.command()
def doctor(
    params: Path = typer.Option(Path("params.yaml"), help="params file to read sim/backbone from"),
    suite: list[str] = typer.Option(None, help="only these suites (default: all five)"),
) -> None:
    """Check the stack offline: versions, LIBERO config/assets, envs, rendering, backbone."""
    from wizard_core.doctor import run_doctor  # noqa: PLC0415

    checks = run_doctor(params if params.is_file() else {}, suites=suite or None)
    for c in checks:
        mark = "[green]ok  [/green]" if c.ok else "[red]FAIL[/red]"
        console.print(f"{mark} {c.name:<22} {c.detail} [dim]({c.seconds:.1f}s)[/dim]", highlight=False, soft_wrap=True)
    failed = [c.name for c in checks if not c.ok]
    if failed:
        console.print(f"[red]doctor: {len(failed)} check(s) failed: {', '.join(failed)}[/red]")
        raise typer.Exit(1)
    console.print(f"doctor: all {len(checks)} checks passed")


def main() -> None:
    app()


if __name__ == "__main__":
    main()
