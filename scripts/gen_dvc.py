"""Generate dvc.yaml from the stage table below (run: `.venv/bin/python scripts/gen_dvc.py`).

Each stage lists exactly the params sections its config reads; its code deps are computed: the
import closure of its entry module (`stages/<name>.py`), function-level imports included, plus
the data files those modules read and `requirements.lock`. tests/test_dvc.py checks dvc.yaml
against this table, the closure, and the stage configs.
"""

from __future__ import annotations

import ast
from pathlib import Path

import yaml

from wizard_core.io.folds import ALL_SUITES, EXPERT_SUITES, FOLDS, SYNTHETIC_SUITES

ROOT = Path(__file__).resolve().parents[1]
EXPERT = list(EXPERT_SUITES)  # the evaluation suites and the meta-training-only tasks of libero_90
PROJECT = ("wizard_core", "stages")
DATA = {"wizard_core/tokenize/rulebook.py": ["wizard_core/tokenize/rulebooks"]}  # non-Python files a module reads


def _module_file(name: str, root: Path) -> str | None:
    base = root / Path(*name.split("."))
    for cand in (base.with_suffix(".py"), base / "__init__.py"):
        if cand.is_file():
            return str(cand.relative_to(root))
    return None


def imported_names(path: Path) -> list[tuple[int, str]]:
    """(line, dotted name) of every absolute import in a file, wherever the statement is; a
    `from a.b import c` yields a.b and a.b.c (c may be a module)."""
    out = []
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out += [(node.lineno, node.module), *((node.lineno, f"{node.module}.{a.name}") for a in node.names)]
    return out


def import_closure(entry: str, root: Path = ROOT) -> list[str]:
    """Project files `entry` imports, transitively (every import statement, wherever it is),
    with the `__init__.py` of each package on the way and the data files of `DATA`."""
    seen: set[str] = set()
    todo = [entry]
    while todo:
        f = todo.pop()
        if f in seen:
            continue
        seen.add(f)
        for _, n in imported_names(root / f):
            if n.split(".")[0] not in PROJECT:
                continue
            parts = n.split(".")
            for k in range(1, len(parts) + 1):  # a.b.c runs a/__init__, a/b/__init__, then a/b/c
                m = _module_file(".".join(parts[:k]), root)
                if m is not None:
                    todo.append(m)
    out = set(seen)
    for f, extra in DATA.items():
        if f in seen:
            out.update(extra)
    return sorted(out)


def code_deps(entry: str) -> list[str]:
    return [*import_closure(entry), "requirements.lock"]


# name -> cmd, code (entry module), deps (data), params, outs, metrics/plots
SNAPS = [f"artifacts/snapshots/{s}" for s in EXPERT]
EMBS = [f"artifacts/embeddings/{s}" for s in EXPERT]
DEMOS = [f"artifacts/demos/{s}" for s in EXPERT]
EXPERTS = [f"artifacts/experts/{s}" for s in EXPERT]
STAGES = {
    "sources": dict(  # always run: DVC cannot see the files behind a path param
        cmd="scripts/py -m stages.sources", code="stages/sources.py",
        deps=[], params=["demos.root", "backbone.checkpoint"],
        outs=["artifacts/sources/demos.json", "artifacts/sources/backbone.json"],
        always_changed=True,
    ),
    "demos": dict(
        matrix={"suite": list(ALL_SUITES)},
        cmd="scripts/py -m stages.demos --suite ${item.suite}", code="stages/demos.py",
        deps=["artifacts/sources/demos.json"],
        params=["demos", "sim", "workers"],
        outs=["artifacts/demos/${item.suite}"],
    ),
    "pretrain": dict(
        cmd="scripts/py -m stages.pretrain", code="stages/pretrain.py",
        deps=["artifacts/demos/libero_90", "artifacts/sources/backbone.json"],
        params=["backbone", "pretrain"],
        outs=["artifacts/backbone"],
        plots=["artifacts/backbone/curve.csv"],
    ),
    "scene_init": dict(
        cmd="scripts/py -m stages.scene_init", code="stages/scene_init.py",
        deps=["artifacts/backbone", *(f"artifacts/demos/{s}" for s in SYNTHETIC_SUITES)],
        params=["experts_stage", "experts", "lora"],
        outs=["artifacts/scene_init"],
    ),
    "experts": dict(
        matrix={"suite": EXPERT},
        cmd="scripts/py -m stages.experts --suite ${item.suite} --phase 1", code="stages/experts.py",
        deps=["artifacts/backbone", "artifacts/demos/${item.suite}", "artifacts/scene_init"],
        params=["lora", "experts", "experts_stage", "workers"],
        outs=["artifacts/experts/${item.suite}"],
    ),
    "snapshots": dict(
        matrix={"suite": EXPERT},
        cmd="scripts/py -m stages.experts --suite ${item.suite} --phase 2", code="stages/experts.py",
        deps=["artifacts/backbone", "artifacts/demos/${item.suite}", "artifacts/experts/${item.suite}"],
        params=["snapshots", "experts", "experts_stage", "lora", "workers"],
        outs=["artifacts/snapshots/${item.suite}"],
    ),
    "embed": dict(
        matrix={"suite": EXPERT},
        cmd="scripts/py -m stages.embed --suite ${item.suite}", code="stages/embed.py",
        deps=["artifacts/backbone", "artifacts/demos/${item.suite}"],
        params=["embed"],
        outs=["artifacts/embeddings/${item.suite}"],
    ),
    "metadataset": dict(
        cmd="scripts/py -m stages.metadataset", code="stages/metadataset.py",
        deps=["artifacts/backbone", *SNAPS, *EMBS],
        params=["metadataset", "lora"],
        outs=["artifacts/metadataset"],
    ),
    "train_meta": dict(
        matrix={"fold": list(FOLDS)},
        cmd="scripts/py -m stages.train_meta --fold ${item.fold}", code="stages/train_meta.py",
        deps=["artifacts/metadataset", "artifacts/backbone", *DEMOS],
        params=["metanet", "loss", "train_meta", "evidence", "embed"],
        outs=["artifacts/metanet/${item.fold}"],
        metrics=["artifacts/metanet/${item.fold}/metrics.json"],
        plots=["artifacts/metanet/${item.fold}/curve.csv"],
    ),
    "generate": dict(
        matrix={"fold": list(FOLDS)},
        cmd="scripts/py -m stages.generate --fold ${item.fold}", code="stages/generate.py",
        deps=["artifacts/metanet/${item.fold}", "artifacts/metadataset", "artifacts/backbone"],
        params=["lora"],
        outs=["artifacts/generated/${item.fold}"],
    ),
    "baselines": dict(
        matrix={"fold": list(FOLDS)},
        cmd="scripts/py -m stages.baselines --fold ${item.fold}", code="stages/baselines.py",
        deps=["artifacts/metadataset", "artifacts/backbone", *EXPERTS, *DEMOS],
        params=["lora", "mt_vla"],
        outs=["artifacts/baselines/${item.fold}"],
    ),
    "evaluate": dict(
        matrix={"fold": list(FOLDS)},
        cmd="scripts/py -m stages.evaluate --fold ${item.fold}", code="stages/evaluate.py",
        deps=["artifacts/backbone", "artifacts/experts", "artifacts/baselines/${item.fold}",
              "artifacts/generated/${item.fold}", "artifacts/demos", "artifacts/metanet/${item.fold}",
              "artifacts/metadataset"],
        params=["evaluate", "sim", "workers"],
        outs=["artifacts/eval/${item.fold}"],
        metrics=["artifacts/eval/${item.fold}/metrics.json"],
    ),
    "closed_loop": dict(  # `make closed-loop`; not part of a fold's report
        cmd="scripts/py -m stages.closed_loop", code="stages/closed_loop.py",
        deps=["artifacts/backbone"],
        params=["closed_loop", "demos", "experts", "lora", "evaluate", "sim", "workers"],
        outs=["artifacts/closed-loop", "artifacts/report/closed-loop"],
        metrics=["artifacts/closed-loop/metrics.json"],
    ),
    "warmstart": dict(  # `make warmstart FOLD=...`; an analysis, not part of a fold's report
        matrix={"fold": list(FOLDS)},
        cmd="scripts/py -m stages.warmstart --fold ${item.fold}", code="stages/warmstart.py",
        deps=["artifacts/backbone", *EXPERTS, *DEMOS, "artifacts/generated/${item.fold}"],
        params=["warmstart", "experts", "lora", "workers"],
        outs=["artifacts/report/warmstart/${item.fold}"],
    ),
    "data_efficiency": dict(  # `make data-efficiency FOLD=...`; an analysis, not part of a fold's report
        matrix={"fold": list(FOLDS)},
        cmd="scripts/py -m stages.data_efficiency --fold ${item.fold}", code="stages/data_efficiency.py",
        deps=["artifacts/metadataset", "artifacts/backbone", *EXPERTS, *DEMOS],
        params=["data_efficiency", "metanet", "loss", "train_meta", "evidence", "evaluate", "sim", "workers"],
        outs=["artifacts/report/data-efficiency/${item.fold}"],
    ),
    "report": dict(
        matrix={"fold": list(FOLDS)},
        cmd="scripts/py -m stages.report --fold ${item.fold}", code="stages/report.py",
        deps=["artifacts/eval/${item.fold}", "artifacts/metanet/${item.fold}", "artifacts/metadataset"],
        outs=["artifacts/report/${item.fold}"],
    ),
}


def render() -> dict:
    stages, metrics, plots = {}, [], []
    for name, s in STAGES.items():
        st = {}
        if "matrix" in s:
            st["matrix"] = s["matrix"]
        st["cmd"] = s["cmd"]
        st["deps"] = [*code_deps(s["code"]), *s["deps"]]
        if s.get("params"):
            st["params"] = list(s["params"])
        outs = []
        for o in s["outs"]:
            outs.append(o)
        st["outs"] = outs
        if s.get("always_changed"):
            st["always_changed"] = True
        stages[name] = st
        for m in s.get("metrics", []):
            metrics.append(m)
        for p in s.get("plots", []):
            plots.append(p)
    # top-level metrics/plots: DVC reads these from the stages' outputs
    return {"stages": stages,
            "metrics": sorted({m.replace("${item.fold}", f) for m in metrics for f in FOLDS}),
            "plots": [{q: {"x": "step", "y": "loss"}} for p in plots
                      for q in ([p.replace("${item.fold}", f) for f in FOLDS] if "${item.fold}" in p else [p])]}


def main() -> None:
    data = render()
    header = "# Generated by scripts/gen_dvc.py — edit the stage table there, then rerun it.\n"
    (ROOT / "dvc.yaml").write_text(header + yaml.safe_dump(data, sort_keys=False, width=120))
    print(f"wrote dvc.yaml with {len(data['stages'])} stages")


if __name__ == "__main__":
    main()
