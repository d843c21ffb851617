"""Progress off a terminal: plain lines with a count, a rate and an ETA, about every 5%."""

from __future__ import annotations

import io
import re

from wizard_core.io.progress import LineProgress, progress_bar


def test_log_lines_every_five_percent_and_the_last():
    out = io.StringIO()
    p = LineProgress("pretrain", total=100, completed=10, stream=out)
    for step in range(11, 101):
        p.update(step, info=f"loss {1 / step:.4f}")
    lines = out.getvalue().splitlines()
    assert len(lines) == 18  # 15, 20, ..., 100
    assert lines[0].startswith("pretrain: 15/100 (15%) loss 0.0667 | ")
    assert lines[-1].startswith("pretrain: 100/100 (100%) loss 0.0100 | ")
    assert all(re.search(r"\| (\d+\.\d\d/s|\d+\.\d s each) \| ETA (\d+:\d\d|-)", ln) for ln in lines), lines
    assert lines[-1].endswith("ETA 0:00")


def test_advance_counts_from_the_start_and_off_a_tty_prints_lines(capsys):
    with progress_bar("embed libero_goal", total=7, tty=False) as bar:
        for _ in range(3):
            bar.advance(2)
        bar.advance(1)
    lines = capsys.readouterr().out.splitlines()
    assert [ln.split(" (")[0] for ln in lines] == [f"embed libero_goal: {k}/7" for k in (2, 4, 6, 7)]
    with progress_bar("x", total=5, enabled=False) as bar:
        bar.advance(5)
    assert capsys.readouterr().out == ""


def test_eta_in_hours():
    p = LineProgress("experts", total=10_000, completed=0, stream=io.StringIO())
    p.t0 -= 100.0  # 100 s for 100 steps: 9,900 left at 1/s
    assert "ETA 2:45:00" in p.line(100)
