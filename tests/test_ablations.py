"""`wizard ablations`: the grids of sweeps/ablations.yaml as checked sweeps on a fold, and the
table collected from `dvc exp show` (gain of the mean errors, success, named errors)."""

from pathlib import Path

import pytest

from wizard_core.evaluate.ablations import collect, load_ablations, render_csv, render_md, render_tex, setting
from wizard_core.io.config import ConfigError

ROOT = Path(__file__).resolve().parents[1]


def _params(tmp_path, evidence: int) -> Path:
    """params.yaml with `demos.evidence` set (the shipped profiles record 1 evidence episode a task)."""
    import yaml

    p = yaml.safe_load((ROOT / "params.yaml").read_text())
    p["demos"]["evidence"] = evidence
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(p))
    return tmp_path / "params.yaml"


def test_the_shipped_grids_are_the_papers_ablations_on_the_fold(tmp_path):
    abl = ROOT / "sweeps" / "ablations.yaml"
    sweeps = load_ablations("goal", abl, _params(tmp_path, 4))
    assert [s.name for s in sweeps] == ["abl-goal-loss", "abl-goal-support", "abl-goal-modality", "abl-goal-averaging"]
    assert all(s.targets == ["evaluate@goal"] for s in sweeps)
    assert all(s.fixed == {"evaluate.methods": ["wizard"]} for s in sweeps)  # base and experts do not change
    assert len(sweeps[0].points) == 4 and {p["evidence.support"] for p in sweeps[1].points} == {1, 2, 4}
    only = load_ablations("tasks", abl, _params(tmp_path, 4), only=["support"])
    assert [s.name for s in only] == ["abl-tasks-support"] and only[0].targets == ["evaluate@tasks"]
    with pytest.raises(ConfigError, match="suport"):
        load_ablations("goal", abl, ROOT / "params.yaml", only=["suport"])


def test_a_support_size_above_the_recorded_evidence_is_skipped_or_an_error(tmp_path):
    abl = ROOT / "sweeps" / "ablations.yaml"
    said = []
    sweeps = load_ablations("goal", abl, _params(tmp_path, 2), log=said.append)
    assert [s.name for s in sweeps] == ["abl-goal-loss", "abl-goal-modality", "abl-goal-averaging"]
    assert said == ["ablations: skipping support: evidence.support [4] exceeds demos.evidence [2], the evidence "
                    "episodes each task records; set demos.evidence >= 4 (a new upstream)"]
    with pytest.raises(ConfigError, match=r"ablation support: evidence.support \[2, 4\] exceeds demos.evidence \[1\]"):
        load_ablations("goal", abl, _params(tmp_path, 1), only=["support"])
    f = tmp_path / "abl.yaml"  # dataset-level averaging pools every episode: |S| is not read
    f.write_text("target: evaluate@{fold}\nablations:\n  s: {evidence.support: [4], evidence.averaging: [dataset]}\n")
    assert len(load_ablations("goal", f, _params(tmp_path, 1), only=["s"])) == 1


def test_a_grid_key_params_lacks_is_an_error_naming_the_ablation(tmp_path):
    f = tmp_path / "abl.yaml"
    f.write_text("target: evaluate@{fold}\nablations:\n  rank: {lora.rnak: [4, 8]}\n")
    with pytest.raises(ConfigError, match=r"rank: grid key 'lora.rnak'"):
        load_ablations("goal", f, ROOT / "params.yaml")


def _metrics(b, e, w) -> dict:
    """metrics.json's shape (method -> measure -> avg); None leaves the method out."""
    rows = {"base": (b, 0.0), "expert": (e, 0.2), "wizard": (w, 0.1)}
    return {m: {"action_error": {"avg": v}, "success": {"avg": s}} for m, (v, s) in rows.items() if v is not None}


def _shown(errors: dict[str, tuple], key="artifacts/eval/goal/metrics.json") -> dict:
    """`exp_show()`'s shape: experiment -> metrics file -> method -> measure -> avg."""
    return {name: {"rev": "0" * 40, "params": {}, "metrics": {key: _metrics(*v)}} for name, v in errors.items()}


def test_rows_carry_the_gain_of_the_mean_errors_and_success(tmp_path):
    f = tmp_path / "abl.yaml"
    f.write_text("target: evaluate@{fold}\nablations:\n  loss: {loss.cos: [false, true]}\n")
    sweeps = load_ablations("goal", f, ROOT / "params.yaml")
    rows = collect(sweeps, "goal", _shown({"abl-goal-loss-0": (0.9, 0.4, 0.8), "abl-goal-loss-1": (0.9, 0.4, 0.9)}))
    assert [r["setting"] for r in rows] == ["cos off", "cos on"]
    assert rows[0]["gain"] == pytest.approx(0.2) and rows[1]["gain"] == pytest.approx(0.0)
    assert rows[0]["success"] == 0.1 and rows[0]["experiment"] == "abl-goal-loss-0"
    md, tex, csv = render_md(rows, "goal"), render_tex(rows), render_csv(rows)
    assert "| loss | cos off | 0.800 | 20.0% | 10.0% | abl-goal-loss-0 |" in md
    assert r"20.0\%" in tex and csv.splitlines()[0].startswith("ablation,setting,experiment,action_error")
    with pytest.raises(ValueError, match="abl-goal-loss-1 is not in"):
        collect(sweeps, "goal", _shown({"abl-goal-loss-0": (0.9, 0.4, 0.8)}))
    with pytest.raises(ValueError, match="abl-goal-loss-0 has no wizard row"):
        collect(sweeps, "goal", _shown({"abl-goal-loss-0": (0.9, 0.4, 0.8), "abl-goal-loss-1": (0.9, 0.4, 0.9)},
                                       key="artifacts/eval/tasks/metrics.json"))


def test_experiments_that_evaluate_wizard_alone_read_base_and_expert_from_the_workspace(tmp_path):
    f = tmp_path / "abl.yaml"
    f.write_text("target: evaluate@{fold}\nfixed: {evaluate.methods: [wizard]}\nablations:\n  loss: {loss.cos: [false]}\n")
    sweeps = load_ablations("goal", f, ROOT / "params.yaml")
    assert sweeps[0].points == [{"loss.cos": False}]
    shown = _shown({"abl-goal-loss-0": (None, None, 0.8)})
    rows = collect(sweeps, "goal", shown, reference=_metrics(0.9, 0.4, 0.85))
    assert rows[0]["gain"] == pytest.approx(0.2) and rows[0]["base_error"] == 0.9 and rows[0]["reference"] == "workspace"
    assert rows[0]["setting"] == "cos off"  # the fixed value is no setting of the row
    assert "workspace's evaluation" in render_md(rows, "goal")
    with pytest.raises(ValueError, match="abl-goal-loss-0 did not evaluate base.*make heldout-goal"):
        collect(sweeps, "goal", shown)
    rows = collect(sweeps, "goal", _shown({"abl-goal-loss-0": (0.95, 0.45, 0.8)}), reference=_metrics(0.9, 0.4, 0.85))
    assert rows[0]["base_error"] == 0.95 and rows[0]["reference"] == "experiment"  # its own where it has them
    assert "workspace's evaluation" not in render_md(rows, "goal")


def test_the_workspace_reference_is_read_only_while_its_evaluation_is_up_to_date(tmp_path, monkeypatch):
    import json
    import subprocess

    import wizard_core.io.sweep as sweep
    from wizard_core.evaluate.ablations import workspace_reference

    monkeypatch.chdir(tmp_path)
    status = {"out": "{}"}
    monkeypatch.setattr(sweep, "run_dvc", lambda args, capture=False: subprocess.CompletedProcess(args, 0, status["out"], ""))
    assert workspace_reference("goal") is None  # no evaluation in the workspace
    (tmp_path / "artifacts/eval/goal").mkdir(parents=True)
    (tmp_path / "artifacts/eval/goal/metrics.json").write_text(json.dumps(_metrics(0.9, 0.4, 0.85)))
    assert workspace_reference("goal")["base"]["action_error"]["avg"] == 0.9
    status["out"] = json.dumps({"train_meta@goal": [{"changed deps": {}}]})
    said = []
    assert workspace_reference("goal", log=said.append) is None
    assert "stale" in said[0] and "train_meta@goal" in said[0]

    def fails(args, capture=False):
        raise RuntimeError("dvc status failed (exit 1)")

    monkeypatch.setattr(sweep, "run_dvc", fails)
    assert workspace_reference("goal", log=said.append) is None and "could not be checked" in said[1]


def test_settings_read_as_short_labels():
    assert setting({"loss.cos": True, "loss.scale": False}) == "cos on, scale off"
    assert setting({"evidence.support": 2}) == "support 2"
