"""The paper's Table 1 layout from an eval folder: rows = methods, columns T1..T10 + Avg, one
block for closed-loop success and one for offline action error (and LIBERO-10's sub-goals A/B);
as markdown, booktabs LaTeX and CSV (`method, measure, T1..T10, Avg`), plus a bar plot."""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

from wizard_core.evaluate.plots import save_figure
from wizard_core.evaluate.protocol import METHODS
from wizard_core.io.atomic import atomic_write_text
from wizard_core.io.folds import FOLD_TO_SUITE, describe, heldout_task_ids

MEASURES = ("success", "action_error", "subgoal_a", "subgoal_b")


def table_columns(fold: str) -> list[tuple[str, str]]:
    """(column, task id): a suite fold's T1..T10 are its tasks 00..09 (the paper's layout); the
    `tasks` fold has one column per held-out task, named `<suite>/<NN>` without the prefix."""
    if fold in FOLD_TO_SUITE:
        return [(f"T{i + 1}", f"{FOLD_TO_SUITE[fold]}/{i:02d}") for i in range(10)]
    return [(t.removeprefix("libero_"), t) for t in heldout_task_ids(fold)]


def table_rows(metrics: dict, fold: str) -> list[dict]:
    rows = []
    for measure in MEASURES:
        for m in METHODS:
            vals = metrics.get(m, {}).get(measure)
            if vals is None:
                continue
            row = {"method": m, "measure": measure}
            for col, task in table_columns(fold):
                row[col] = vals.get(task)
            row["Avg"] = vals.get("avg")
            rows.append(row)
    return rows


def _fmt(v, measure) -> str:
    if v is None:
        return "-"
    return f"{100 * v:.1f}" if measure != "action_error" else f"{v:.3f}"


def render(rows: list[dict], fold: str) -> tuple[str, str, str]:
    cols = [c for c, _ in table_columns(fold)] + ["Avg"]
    out = io.StringIO()
    w = csv.DictWriter(out, fieldnames=["method", "measure", *cols])
    w.writeheader()
    for r in rows:
        w.writerow({k: ("" if r[k] is None else r[k]) for k in ["method", "measure", *cols]})
    md = [f"# {describe(fold).capitalize()} (fold `{fold}`)", ""]
    tex = ["\\begin{tabular}{l" + "c" * len(cols) + "}", "\\toprule"]
    for measure in MEASURES:
        block = [r for r in rows if r["measure"] == measure]
        if not block:
            continue
        title = {"success": "Success rate (%)", "action_error": "Offline action error (lower is better)",
                 "subgoal_a": "Sub-goal A success (%)", "subgoal_b": "Sub-goal B success (%)"}[measure]
        md += [f"## {title}", "", "| method | " + " | ".join(cols) + " |", "|---|" + "---|" * len(cols)]
        tex += [f"\\multicolumn{{{len(cols) + 1}}}{{l}}{{{title}}} \\\\", "\\midrule",
                "Method & " + " & ".join(cols) + " \\\\", "\\midrule"]
        for r in block:
            cells = [_fmt(r[c], measure) for c in cols]
            md.append(f"| {r['method']} | " + " | ".join(cells) + " |")
            tex.append(f"{r['method']} & " + " & ".join(cells) + " \\\\")
        md.append("")
        tex.append("\\midrule")
    tex[-1] = "\\bottomrule"
    tex.append("\\end{tabular}")
    return "\n".join(md) + "\n", "\n".join(tex) + "\n", out.getvalue()


def bar_plot(rows: list[dict], path: Path, fold: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    succ = [r for r in rows if r["measure"] == "success"]
    cols = [c for c, _ in table_columns(fold)]
    fig, ax = plt.subplots(figsize=(10, 3.5))
    width = 0.8 / max(1, len(succ))
    for i, r in enumerate(succ):
        xs = [k + i * width for k in range(len(cols))]
        ax.bar(xs, [100 * (r[c] or 0) for c in cols], width, label=r["method"])
    ax.set_xticks([k + 0.4 - width / 2 for k in range(len(cols))], cols)
    ax.set_ylabel("success (%)")
    ax.set_title(f"Per-task success, {describe(fold)}")
    ax.legend(fontsize=7, ncol=5)
    fig.tight_layout()
    save_figure(fig, path)


def run_report(eval_dir: Path, fold: str, out_dir: Path) -> dict:
    metrics = json.loads((eval_dir / "metrics.json").read_text())
    rows = table_rows(metrics, fold)
    md, tex, csv_text = render(rows, fold)
    errs = {m: (v.get("errors", 0), v.get("episodes", 0)) for m, v in metrics.items() if v.get("errors")}
    if errs:  # crashed episodes are left out of the success rates above; say how many
        md += ("## Episodes that errored (left out of the success rates)\n\n"
               + "".join(f"- {m}: {e} of {n}\n" for m, (e, n) in errs.items()) + "\n")
    cut = sorted({v["max_steps"] for v in metrics.values() if v.get("max_steps") is not None})
    if cut:
        md += (f"Episodes were cut at {', '.join(map(str, cut))} steps (`evaluate.max_steps`), not the suites' "
               "official horizons: these success rates are not comparable with the paper's.\n")
    out_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out_dir / "table.md", md)
    atomic_write_text(out_dir / "table.tex", tex)
    atomic_write_text(out_dir / "table.csv", csv_text)
    bar_plot(rows, out_dir / "success.png", fold)
    if (eval_dir / "ladder.json").is_file():
        from wizard_core.evaluate.ladder import render as render_ladder

        lad_md, lad_csv = render_ladder(json.loads((eval_dir / "ladder.json").read_text()))
        atomic_write_text(out_dir / "ladder.md", lad_md)
        atomic_write_text(out_dir / "ladder.csv", lad_csv)
    return {"rows": len(rows), "table": str(out_dir / "table.md")}
