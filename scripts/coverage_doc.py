"""Render docs/scripted_expert.md from `wizard demos check --format json` outputs.

    for s in libero_spatial libero_object libero_goal libero_10; do
        .venv/bin/wizard demos check --suite $s --init-states 3 --format json > cov/$s.json; done
    .venv/bin/wizard demos check --suite libero_90 --init-states 2 --format json > cov/libero_90.json
    .venv/bin/python scripts/coverage_doc.py cov/ "<git commit>"

The "What falls short and why" section is docs/scripted_expert_notes.md, included verbatim.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TARGETS = {"eval": (0.9, 36), "libero_90": (0.8, 30)}


def main() -> None:
    src, commit = Path(sys.argv[1]), sys.argv[2]
    out = ["# Scripted expert coverage", "",
           "Success of the scripted expert (`wizard_core/sim/scripted/`), physics only, from LIBERO's",
           "official init states (measurement only: demos are recorded from fresh layouts, never from",
           f"these states). Code at commit `{commit}`. Commands:", "", "```",
           "wizard demos check --suite <suite> --init-states 3 --format json   # the four evaluation suites",
           "wizard demos check --suite libero_90 --init-states 2 --format json",
           "python scripts/coverage_doc.py <folder of those json files> <commit>", "```", "", ""]
    ev_good = ev_n = 0
    summary = []
    for suite in ("libero_spatial", "libero_object", "libero_goal", "libero_10", "libero_90"):
        f = src / f"{suite}.json"
        if not f.is_file() or not f.read_text().strip():
            out += [f"## {suite}", "", "(not measured)", ""]
            continue
        text = f.read_text()
        rows = json.loads(text[text.index("[\n"):])  # tolerate log lines before the JSON
        thr = 0.8 if suite == "libero_90" else 0.9
        good = sum(r["success_rate"] >= thr for r in rows)
        mean = sum(r["success_rate"] for r in rows) / len(rows)
        if suite != "libero_90":
            ev_good += good
            ev_n += len(rows)
        summary.append(f"| {suite} | {good}/{len(rows)} at >= {thr:.0%} | {mean:.0%} |")
        out += [f"## {suite}", "", f"{good}/{len(rows)} tasks at >= {thr:.0%}; mean success {mean:.0%}.", "",
                "| task | success | mean steps | prompt |", "|---|---|---|---|"]
        out += [f"| {r['task']} | {r['success_rate']:.0%} | {r['mean_steps']} | {r['prompt']} |" for r in rows]
        out.append("")
    head = ["## Summary against the targets", "",
            "Targets (issue: demonstrations): >= 90% on at least 36 of the 40 tasks of the four evaluation",
            "suites, >= 80% on at least 30 libero_90 tasks.", "", "| suite | tasks meeting the bar | mean |", "|---|---|---|",
            *summary, "", f"Evaluation suites: {ev_good}/{ev_n} tasks at >= 90% (target 36/40).", ""]
    # the hand-written analysis of the misses lives next to the generated tables
    fails = (ROOT / "docs" / "scripted_expert_notes.md").read_text().rstrip("\n").split("\n") + [""]
    n_head = out.index("```", out.index("```") + 1) + 2  # after the closing code fence
    text = "\n".join(out[:n_head] + head + fails + out[n_head:]) + "\n"
    (ROOT / "docs" / "scripted_expert.md").write_text(text)
    print(f"wrote docs/scripted_expert.md ({ev_good}/{ev_n} evaluation tasks at >= 90%)")


if __name__ == "__main__":
    main()
