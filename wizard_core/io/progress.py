"""Progress of a long loop: a rich bar on a terminal, plain lines in a log file.

    with progress_bar("pretrain", total=9600, completed=0) as bar:
        for step in ...:
            bar.update(step + 1, info="loss 0.1234")

Off a TTY (a `make heldout-goal > log` or a CI job) a bar would render nothing, so the same
calls print `name: 120/9600 (1%) loss 0.1234 | 2.31/s | ETA 1:08:24` about every 5% of the
total and at the end.
"""

from __future__ import annotations

import sys
import time
from contextlib import contextmanager


def _clock(seconds: float) -> str:
    s = int(round(seconds))
    return f"{s // 3600}:{s % 3600 // 60:02d}:{s % 60:02d}" if s >= 3600 else f"{s // 60}:{s % 60:02d}"


class LineProgress:
    """Plain progress lines: every `every` units (default ~5% of the total) and the last."""

    def __init__(self, name: str, total: int, completed: int = 0, every: int | None = None, stream=None):
        self.name, self.total, self.start = name, total, completed
        self.every = every or max(1, total // 20)
        self.stream = stream or sys.stdout
        self.t0 = time.perf_counter()
        self.last = self.done = completed  # last printed, last seen

    def line(self, completed: int, info: str = "") -> str:
        dt = time.perf_counter() - self.t0
        rate = (completed - self.start) / dt if dt > 0 else 0.0
        eta = (self.total - completed) / rate if rate > 0 else float("nan")
        pct = 100 * completed / self.total if self.total else 100.0
        parts = [f"{self.name}: {completed}/{self.total} ({pct:.0f}%)" + (f" {info}" if info else ""),
                 f"{rate:.2f}/s" if rate >= 0.1 else f"{1 / rate:.1f} s each" if rate > 0 else "-",
                 f"ETA {_clock(eta)}" if eta == eta else "ETA -"]
        return " | ".join(parts)

    def update(self, completed: int, info: str = "") -> None:
        self.done = completed
        if completed - self.last >= self.every or (completed >= self.total > self.last):
            self.last = completed
            print(self.line(completed, info), file=self.stream, flush=True)

    def advance(self, n: int = 1, info: str = "") -> None:
        self.update(self.done + n, info)


class _RichProgress:
    def __init__(self, name: str, total: int, completed: int = 0):
        from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

        self.bar = Progress(TextColumn(f"[bold]{name}"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
                            TextColumn("{task.fields[info]}"), TimeRemainingColumn(), transient=True)
        self.bar.start()
        self.task = self.bar.add_task(name, total=total, completed=completed, info="")
        self.done = completed

    def update(self, completed: int, info: str = "") -> None:
        self.done = completed
        self.bar.update(self.task, completed=completed, info=info)

    def advance(self, n: int = 1, info: str = "") -> None:
        self.update(self.done + n, info)


class _Silent:
    def update(self, completed: int, info: str = "") -> None:
        pass

    def advance(self, n: int = 1, info: str = "") -> None:
        pass


@contextmanager
def progress_bar(name: str, total: int, completed: int = 0, enabled: bool = True, tty: bool | None = None):
    """A bar on a terminal, `LineProgress` otherwise, nothing when not `enabled`."""
    if not enabled or total <= 0:
        yield _Silent()
        return
    if tty if tty is not None else sys.stdout.isatty():
        p = _RichProgress(name, total, completed)
        try:
            yield p
        finally:
            p.bar.stop()
    else:
        yield LineProgress(name, total, completed)
