"""Generate dvc.yaml from the stage table below (run: `.venv/bin/python scripts/gen_dvc.py`).

Each stage lists exactly the params sections its config reads and the code it runs;
tests/test_dvc.py checks dvc.yaml against this table and against the stage configs.
"""

from __future__ import annotations

from pathlib import Path

import yaml

from wizard_core.io.folds import EVAL_SUITES, FOLDS, SUITES

ROOT = Path(__file__).resolve().parents[1]
EVAL = list(EVAL_SUITES)
CORE = ["wizard_core/io", "wizard_core/__init__.py", "requirements.lock"]  # the locked versions are an input too
SIM = ["wizard_core/sim"]
BACKBONE = ["wizard_core/backbone", "wizard_core/lora"]
DATA = ["wizard_core/data"]
TRAIN = ["wizard_core/train", "wizard_core/experts.py"]
TOK = ["wizard_core/tokenize"]
META = ["wizard_core/metadataset", "wizard_core/embed"]
NET = ["wizard_core/metanet"]
EVALC = ["wizard_core/evaluate"]

# name -> (cmd, deps, params, outs, extras)
STAGES = {
    "demos": dict(
        matrix={"suite": list(SUITES)},
        cmd="scripts/py -m stages.demos --suite ${item.suite}",
        deps=["stages/demos.py", "stages/common.py", *CORE, *SIM, *DATA],
        params=["demos", "sim"],
        outs=["artifacts/demos/${item.suite}"],
    ),
    "pretrain": dict(
        cmd="scripts/py -m stages.pretrain",
        deps=["stages/pretrain.py", "stages/common.py", "artifacts/demos/libero_90", *CORE, *BACKBONE, *DATA, *TRAIN],
        params=["backbone", "pretrain"],
        outs=["artifacts/backbone"],
        plots=["artifacts/backbone/curve.csv"],
    ),
    "experts": dict(
        matrix={"suite": EVAL},
        cmd="scripts/py -m stages.experts --suite ${item.suite} --phase 1",
        deps=["stages/experts.py", "stages/common.py", "wizard_core/experts_stage.py", "artifacts/backbone",
              "artifacts/demos/${item.suite}", *CORE, *BACKBONE, *DATA, *TRAIN],
        params=["lora", "experts", "experts_stage"],
        outs=["artifacts/experts/${item.suite}"],
    ),
    "snapshots": dict(
        matrix={"suite": EVAL},
        cmd="scripts/py -m stages.experts --suite ${item.suite} --phase 2",
        deps=["stages/experts.py", "stages/common.py", "wizard_core/experts_stage.py", "artifacts/backbone",
              "artifacts/demos/${item.suite}", "artifacts/experts/${item.suite}", *CORE, *BACKBONE, *DATA, *TRAIN],
        params=["snapshots", "experts", "experts_stage", "lora"],
        outs=["artifacts/snapshots/${item.suite}"],
    ),
    "embed": dict(
        matrix={"suite": EVAL},
        cmd="scripts/py -m stages.embed --suite ${item.suite}",
        deps=["stages/embed.py", "stages/common.py", "artifacts/backbone", "artifacts/demos/${item.suite}",
              *CORE, *BACKBONE, *DATA, *META],
        params=["embed"],
        outs=["artifacts/embeddings/${item.suite}"],
    ),
    "metadataset": dict(
        cmd="scripts/py -m stages.metadataset",
        deps=["stages/metadataset.py", "stages/common.py", "artifacts/backbone",
              *[f"artifacts/snapshots/{s}" for s in EVAL], *[f"artifacts/embeddings/{s}" for s in EVAL],
              *CORE, *BACKBONE, *TOK, *META],
        params=["metadataset", "lora"],
        outs=["artifacts/metadataset"],
    ),
    "train_meta": dict(
        matrix={"fold": list(FOLDS)},
        cmd="scripts/py -m stages.train_meta --fold ${item.fold}",
        deps=["stages/train_meta.py", "stages/common.py", "artifacts/metadataset", "artifacts/backbone",
              *[f"artifacts/demos/{s}" for s in EVAL], *CORE, *TOK, *META, *NET, *BACKBONE, *DATA, *TRAIN],
        params=["metanet", "loss", "train_meta", "evidence", "embed"],
        outs=["artifacts/metanet/${item.fold}"],
        metrics=["artifacts/metanet/${item.fold}/metrics.json"],
        plots=["artifacts/metanet/${item.fold}/curve.csv"],
    ),
    "generate": dict(
        matrix={"fold": list(FOLDS)},
        cmd="scripts/py -m stages.generate --fold ${item.fold}",
        deps=["stages/generate.py", "stages/common.py", "artifacts/metanet/${item.fold}", "artifacts/metadataset",
              "artifacts/backbone", *CORE, *BACKBONE, *TOK, *META, *NET],
        params=["lora"],
        outs=["artifacts/generated/${item.fold}"],
    ),
    "baselines": dict(
        matrix={"fold": list(FOLDS)},
        cmd="scripts/py -m stages.baselines --fold ${item.fold}",
        deps=["stages/baselines.py", "stages/common.py", "artifacts/metadataset", "artifacts/backbone",
              *[f"artifacts/experts/{s}" for s in EVAL], *[f"artifacts/demos/{s}" for s in EVAL],
              *CORE, *BACKBONE, *DATA, *TRAIN, *EVALC],
        params=["lora", "mt_vla"],
        outs=["artifacts/baselines/${item.fold}"],
    ),
    "evaluate": dict(
        matrix={"fold": list(FOLDS)},
        cmd="scripts/py -m stages.evaluate --fold ${item.fold}",
        deps=["stages/evaluate.py", "stages/common.py", "artifacts/backbone", "artifacts/experts",
              "artifacts/baselines/${item.fold}", "artifacts/generated/${item.fold}", "artifacts/demos",
              "artifacts/metanet/${item.fold}", "artifacts/metadataset",
              *CORE, *SIM, *BACKBONE, *DATA, *EVALC, "wizard_core/experts.py", *TOK, *META, *NET],
        params=["evaluate", "sim"],
        outs=["artifacts/eval/${item.fold}"],
        metrics=["artifacts/eval/${item.fold}/metrics.json"],
    ),
    "report": dict(
        matrix={"fold": list(FOLDS)},
        cmd="scripts/py -m stages.report --fold ${item.fold}",
        deps=["stages/report.py", "artifacts/eval/${item.fold}", *EVALC],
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
        st["deps"] = list(s["deps"])
        if s.get("params"):
            st["params"] = list(s["params"])
        outs = []
        for o in s["outs"]:
            outs.append(o)
        st["outs"] = outs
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
