"""Figures written atomically: the analyses' PNGs appear whole or not at all."""

from __future__ import annotations

from pathlib import Path


def save_figure(fig, path: Path, dpi: int = 120) -> None:
    """Save a matplotlib figure to `path` (through a hidden temporary beside it) and close it."""
    import matplotlib.pyplot as plt

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp.png")
    fig.savefig(tmp, dpi=dpi)
    plt.close(fig)
    tmp.replace(path)
