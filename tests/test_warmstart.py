"""`wizard warmstart`: fine-tuning from a generated adapter and from the standard init, with the
same budget, each followed by its held-out action error from step 0; held-out tasks only; a rerun
resumes."""

from __future__ import annotations

import json
import shutil

import pytest
import torch
import yaml
from pipeline_fixtures import RANK, make_demos


def test_marks_are_the_first_step_reaching_each_target_and_null_when_none_does():
    from wizard_core.evaluate.warmstart import marks

    curve = [{"step": 0, "error": 1.0}, {"step": 5, "error": 0.6}, {"step": 10, "error": 0.45}, {"step": 15, "error": 0.5}]
    assert marks(curve, base=1.0, expert=0.5) == {"expert": 10, "gain90": 10}  # gain90: error <= 0.55
    assert marks(curve, base=1.0, expert=0.7) == {"expert": 5, "gain90": 5}
    assert marks(curve, base=1.0, expert=0.2) == {"expert": None, "gain90": None}
    assert marks(curve, base=0.5, expert=0.7) == {"expert": None, "gain90": None}  # the expert is worse: no gain


def test_warm_start_follows_both_inits_from_step_zero_and_resumes(tmp_path, tiny_backbone, monkeypatch):
    import wizard_core.evaluate.warmstart as ws
    from wizard_core.experts import PolicyTrainConfig, offline_action_error, train_expert
    from wizard_core.lora import LoraSettings, load_merged
    from wizard_core.train import TrainConfig

    art = tmp_path / "artifacts"
    demos = make_demos(art / "demos", "libero_goal")
    tiny_backbone.save(art / "backbone")
    lora = LoraSettings(rank=RANK, alpha=RANK)
    train = {"steps": 6, "batch_size": 4, "lr": 1e-3, "warmup_steps": 1, "log_every": 1, "checkpoint_every": 0}
    expert_cfg = PolicyTrainConfig(train=TrainConfig(**train), image_shift=2, compile=False)
    task = "libero_goal/00"
    info = train_expert(tiny_backbone, lora, task, demos, art / "experts" / task, expert_cfg, progress=False)
    generated = tmp_path / "generated"  # the expert's own adapter stands in for a generated one
    gen = generated / task
    gen.parent.mkdir(parents=True)
    (art / "experts" / task / "adapter").rename(gen)
    params = tmp_path / "params.yaml"
    params.write_text(yaml.safe_dump({"experts": {"train": train, "image_shift": 2, "compile": False},
                                      "lora": {"rank": RANK, "alpha": float(RANK)}}))
    pre, post = tiny_backbone.make_processors()
    gen_error = offline_action_error(load_merged(tiny_backbone.policy, gen), pre, post, demos, task)["action_error"]

    with pytest.raises(ValueError, match="not held-out tasks"):
        ws.run_warmstart("goal", art, generated, params, tmp_path / "bad", tasks=["libero_object/00"], workers=1)
    with pytest.raises(FileNotFoundError, match="no generated adapter"):
        ws.run_warmstart("goal", art, tmp_path / "nowhere", params, tmp_path / "bad", workers=1)

    out = tmp_path / "ws"
    rec = ws.run_warmstart("goal", art, generated, params, out, steps=4, every=2, workers=1, progress=False)
    runs = rec["runs"][task]
    base = info["heldout_action_error"]["base"]
    assert runs["standard"]["curve"][0]["error"] == pytest.approx(base, abs=1e-5)  # standard init = the base policy
    assert runs["generated"]["curve"][0]["error"] == pytest.approx(gen_error, abs=1e-4)
    assert runs["generated"]["curve"][0]["error"] != pytest.approx(base, abs=1e-4)
    for init in ws.INITS:
        assert [c["step"] for c in runs[init]["curve"]] == [0, 2, 4] and runs[init]["steps"] == 4
        assert runs[init]["curve"][-1]["error"] != runs[init]["curve"][0]["error"]  # it trained
        assert runs[init]["marks"] == ws.marks(runs[init]["curve"], base, info["heldout_action_error"]["expert"])
    s = rec["summary"]
    assert s["tasks"] == [task] and s["standard"]["mean_error_by_step"]["0"] == pytest.approx(base, abs=1e-5)
    md, csv_text = ws.render(rec)
    assert f"| {task} | generated |" in md and csv_text.count("\n") == 3
    tex = ws.render_tex(rec)
    assert tex.startswith(r"\begin{tabular}{lccccccc}") and r"Reached 90\% gain" in tex
    assert tex.count(r" \\") == 3 and "\ngenerated & " in tex and "\nstandard & " in tex
    ws.plot(rec, out / "warmstart.png")
    assert (out / "warmstart.png").stat().st_size > 1000

    # a no-op generated adapter (A = B = 0, the gate's): its pairs get the standard A0, so it
    # trains exactly as the standard init does (B A = 0 either way) instead of not at all
    from safetensors.torch import load_file, save_file

    zero = tmp_path / "zero" / task
    shutil.copytree(gen, zero)
    sd = load_file(str(zero / "adapter_model.safetensors"))
    save_file({k: torch.zeros_like(v) for k, v in sd.items()}, str(zero / "adapter_model.safetensors"))
    z = ws.run_warmstart("goal", art, tmp_path / "zero", params, tmp_path / "ws0", steps=4, every=2, workers=1,
                         progress=False)["runs"][task]
    assert z["generated"]["revived_pairs"] == sum(".lora_A." in k for k in sd) > 0
    assert z["generated"]["curve"] == z["standard"]["curve"] == runs["standard"]["curve"]

    def no_rerun(job):
        raise AssertionError(f"{job.task_id} {job.init} reran")

    monkeypatch.setattr(ws, "warm_start_run", no_rerun)
    again = ws.run_warmstart("goal", art, generated, params, out, steps=4, every=2, workers=1, progress=False)
    assert again["runs"] == json.loads((out / "warmstart.json").read_text())["runs"] == rec["runs"]
    with pytest.raises(ValueError, match="another fold, steps or every"):
        ws.run_warmstart("goal", art, generated, params, out, steps=6, every=2, workers=1)
