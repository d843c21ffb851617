"""Sweep files (`wizard sweep`, `make sweep`): the grid's cartesian product, keys checked against
params.yaml, values passed to `dvc exp run -S` in YAML's spelling."""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_a_grid_is_its_cartesian_product_in_yaml_spelling(tmp_path):
    import yaml

    from wizard_core.io.sweep import load_sweep, point_params

    f = tmp_path / "abl.yaml"
    f.write_text("target: report@goal train_meta@tasks\njobs: 2\ngrid:\n  loss.cos: [false, true]\n"
                 "  train_meta.steps: [600, 1200]\n  metanet.channels: [[8, 8]]\n")
    sw = load_sweep(f, ROOT / "params.yaml")
    assert sw.name == "abl" and sw.targets == ["report@goal", "train_meta@tasks"] and sw.jobs == 2
    assert len(sw.points) == 4 and sw.points[0] == {"loss.cos": False, "train_meta.steps": 600, "metanet.channels": [8, 8]}
    text = (ROOT / "params.yaml").read_text()
    assert point_params(text, {}) == text  # written as the profiles render it: nothing else moves
    new = point_params(text, sw.points[-1])
    assert new.splitlines()[:3] == text.splitlines()[:3]  # the header comments stay
    before, after = yaml.safe_load(text), yaml.safe_load(new)
    assert after["loss"]["cos"] is True and after["train_meta"]["steps"] == 1200 and after["metanet"]["channels"] == [8, 8]
    assert after["train_meta"]["precision"] == before["train_meta"]["precision"] == "no"  # not YAML 1.1's false
    after["loss"]["cos"], after["train_meta"]["steps"] = before["loss"]["cos"], before["train_meta"]["steps"]
    after["metanet"]["channels"] = before["metanet"]["channels"]
    assert after == before


def test_fixed_values_are_kept_apart_from_the_grids_points(tmp_path):
    from wizard_core.io.sweep import load_sweep

    f = tmp_path / "s.yaml"
    f.write_text("target: evaluate@goal\ngrid:\n  loss.cos: [false, true]\nfixed:\n  evaluate.methods: [wizard]\n")
    sw = load_sweep(f, ROOT / "params.yaml")
    assert sw.points == [{"loss.cos": False}, {"loss.cos": True}] and sw.fixed == {"evaluate.methods": ["wizard"]}
    assert sw.plan() == [  # what `--dry-run` prints: each experiment's settings, fixed ones included
        's-0: {"evaluate.methods": ["wizard"], "loss.cos": false} -> dvc exp run --queue evaluate@goal',
        's-1: {"evaluate.methods": ["wizard"], "loss.cos": true} -> dvc exp run --queue evaluate@goal']


@pytest.mark.parametrize("text, match", [
    ("target: report@goal\ngrid:\n  loss.coss: [true]\n", "grid key 'loss.coss' is not a value"),
    ("target: report@goal\ngrid:\n  loss: [true]\n", "names a section"),
    ("target: report@goal\ngrid:\n  loss.cos: true\n", "must list its values"),
    ("grid:\n  loss.cos: [true]\n", "target must name the stage"),
    ("target: report@goal\njobs: 0\ngrid:\n  loss.cos: [true]\n", "jobs must be a positive integer"),
    ("target: report@goal\ngrids:\n  loss.cos: [true]\n", "unknown key"),
    ("target: report@goal\ngrid:\n  loss.cos: [true]\nfixed:\n  evaluate.metods: [wizard]\n",
     "fixed key 'evaluate.metods' is not a value"),
    ("target: report@goal\ngrid:\n  loss.cos: [true]\nfixed: [evaluate.methods]\n", "fixed must map"),
    ("target: report@goal\ngrid:\n  loss.cos: [true]\nfixed:\n  loss.cos: false\n", "both in the grid and fixed"),
])
def test_a_bad_sweep_file_is_named_with_its_key(tmp_path, text, match):
    from wizard_core.io.config import ConfigError
    from wizard_core.io.sweep import load_sweep

    f = tmp_path / "bad.yaml"
    f.write_text(text)
    with pytest.raises(ConfigError, match=match):
        load_sweep(f, ROOT / "params.yaml")


def test_the_shipped_sweeps_parse():
    import yaml

    from wizard_core.evaluate.ablations import load_ablations
    from wizard_core.io.sweep import load_sweep

    for f in sorted((ROOT / "sweeps").glob("*.yaml")):
        if "ablations" in yaml.safe_load(f.read_text()):  # a set of named grids: `wizard ablations`
            assert all(s.points for s in load_ablations("goal", f, ROOT / "params.yaml")), f
        else:
            assert load_sweep(f, ROOT / "params.yaml").points, f
