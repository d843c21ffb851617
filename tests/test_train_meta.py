"""train_meta on a synthetic meta-dataset: only training-suite rows reach training; the model,
curve and metrics are written; generated adapters load with PEFT; `wizard adapt` works."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from pipeline_fixtures import RANK, build_all


@pytest.fixture(scope="module")
def trained(tmp_path_factory, tiny_backbone, small_cfg):
    from wizard_core.metadataset import EvidenceConfig
    from wizard_core.metanet import LossConfig, MetaNetConfig
    from wizard_core.metanet.train import run_train_meta
    from wizard_core.train import TrainConfig

    tmp = tmp_path_factory.mktemp("meta")
    built = build_all(tmp, tiny_backbone)
    bb_dir = tiny_backbone.save(tmp / "backbone")
    net_cfg = MetaNetConfig(channels=[8, 8, 8, 16], block_heights=[8, 8, 4, 4], kernel=3, dropout=0.0, scale_hidden=32)
    out = tmp / "metanet" / "goal"
    metrics = run_train_meta(built["md"], "goal", out, net_cfg, LossConfig(), TrainConfig(steps=30, batch_size=4, lr=3e-3,
                            warmup_steps=3, log_every=5, checkpoint_every=10), EvidenceConfig(), progress=False,
                            extra_info={"backbone": str(bb_dir), "embed": {"frames": 2, "cameras": ["image", "image2"]}})
    return built, out, metrics, bb_dir, tmp


def test_no_heldout_row_reaches_training(trained, tiny_backbone, monkeypatch):
    """Record every row the batch function reads while training a fresh fold-'object' model."""
    from wizard_core.metadataset import EvidenceConfig, MetaDataset
    from wizard_core.metanet import LossConfig, MetaNetConfig
    from wizard_core.metanet import train as tm
    from wizard_core.train import TrainConfig

    built, *_ , tmp = trained
    seen = []
    real = MetaDataset.read_row

    def spy(self, row):
        seen.append(row)
        return real(self, row)

    monkeypatch.setattr(MetaDataset, "read_row", spy)
    net_cfg = MetaNetConfig(channels=[4, 4], block_heights=[4, 4], kernel=3, dropout=0.0, scale_hidden=8)
    # what reads held-out rows after training (their metrics) is left out of the record
    monkeypatch.setattr(tm, "reconstruction_metrics", lambda *a, **k: {"summary": {}})
    monkeypatch.setattr(tm, "expert_spread", lambda *a, **k: {})
    for cfg in (net_cfg, MetaNetConfig(channels=[4, 4], block_heights=[4, 4], kernel=3, dropout=0.0, scale_hidden=8,
                                       target="residual", predict="b", decoder="linear", code_dim=4)):
        seen.clear()
        tm.run_train_meta(built["md"], "object", tmp / f"spy-{cfg.target}", cfg, LossConfig(),
                         TrainConfig(steps=6, batch_size=4, lr=1e-3), EvidenceConfig(), progress=False)
        assert seen and all(r["suite"] != "libero_object" for r in seen)


def test_outputs_and_metrics(trained):
    _, out, metrics, _, _ = trained
    for f in ("model.safetensors", "config.json", "curve.csv", "metrics.json", "train_log.jsonl"):
        assert (out / f).is_file(), f
    info = json.loads((out / "config.json").read_text())
    assert info["heldout_suite"] == "libero_goal" and all(not t.startswith("libero_goal") for t in info["train_tasks"])
    assert set(metrics["heldout"]["tasks"]) == {"libero_goal/00", "libero_goal/01"}
    for split in ("train", "heldout"):
        s = metrics[split]["summary"]
        assert -1.0 <= s["wizard"]["dw_cosine"] <= 1.0 and s["wizard"]["norm_ratio"] >= 0
        # the no-op reference (the expert's A, B = 0) does nothing: zero in weight space,
        # however close its raw tokens are
        assert s["no_op"]["dw_cosine"] == 0.0 and s["no_op"]["norm_ratio"] == 0.0
        assert s["no_op"]["token_cosine"] > 0.5
    spread = metrics["expert_spread"]["train"]
    assert spread["tasks"] >= 2 and -1 <= spread["between_tasks_dw_cosine"] <= 1
    sep = metrics["embedding_separation"]
    assert sep["between_task_distance"] > 0 and sep["tasks"] == 5
    lines = (out / "curve.csv").read_text().splitlines()
    assert lines[0].startswith("step,loss,lr") and len(lines) == 1 + 6


def test_generated_adapters_load_with_peft(trained, tiny_backbone, small_cfg, tmp_path):
    import copy

    from conftest import chunk, make_obs
    from peft import PeftModel

    from wizard_core.lora import LoraSettings
    from wizard_core.metanet.generate import run_generate

    built, out, _, _, _ = trained
    gen = tmp_path / "generated" / "goal"
    rep = run_generate(out, built["md"], tiny_backbone, LoraSettings(rank=RANK, alpha=RANK), gen)
    assert set(rep["adapters"]) == {"libero_goal/00", "libero_goal/01"}
    path = gen / "libero_goal" / "00"
    assert (path / "adapter_config.json").is_file() and (path / "adapter_model.safetensors").is_file()
    base = copy.deepcopy(tiny_backbone.policy)
    pre, _ = tiny_backbone.make_processors()
    obs = make_obs(small_cfg)
    before = chunk(base, pre, obs)
    loaded = PeftModel.from_pretrained(base, str(path))
    after = chunk(loaded, pre, obs)
    assert after.shape == before.shape and torch.isfinite(after).all()
    assert not torch.allclose(after, before)  # the generated LoRA changes the policy


def test_wizard_adapt_from_dataset_episode_and_errors(trained, tmp_path):
    from typer.testing import CliRunner

    from wizard_core.cli import app

    built, out, _, bb_dir, _ = trained
    demos = built["demos"]["libero_goal"]
    res = CliRunner().invoke(app, ["adapt", "--checkpoint", str(out), "--prompt", "turn on the stove",
                                   "--dataset", str(demos), "--episode", "0", "--out", str(tmp_path / "a")])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "a" / "adapter_model.safetensors").is_file()
    import copy

    from peft import PeftModel

    from wizard_core.backbone import load_backbone

    bb = load_backbone(bb_dir)
    PeftModel.from_pretrained(copy.deepcopy(bb.policy), str(tmp_path / "a"))  # loads unchanged
    new = CliRunner().invoke(app, ["adapt", "--checkpoint", str(out), "--prompt", "juggle three oranges",
                                   "--dataset", str(demos), "--out", str(tmp_path / "new")])
    assert new.exit_code == 0, new.output  # words the backbone never saw: spelled out, and named
    assert "juggle" in new.output and (tmp_path / "new" / "adapter_model.safetensors").is_file()
    unseen = json.loads((tmp_path / "new" / "wizard_adapt.json").read_text())["unseen_words"]
    assert unseen == ["juggle", "three", "oranges"]
    bad = CliRunner().invoke(app, ["adapt", "--checkpoint", str(out), "--prompt", "  ",
                                   "--dataset", str(demos), "--out", str(tmp_path / "b")])
    assert bad.exit_code != 0 and "empty prompt" in bad.output
    vid = tmp_path / "broken.mp4"
    vid.write_bytes(b"not a video at all")
    bad = CliRunner().invoke(app, ["adapt", "--checkpoint", str(out), "--prompt", "turn on the stove",
                                   "--video", str(vid), "--out", str(tmp_path / "c")])
    assert bad.exit_code != 0 and "broken.mp4" in bad.output
    assert not (tmp_path / "b").exists() and not (tmp_path / "c").exists()
    # --out: an adapter folder is replaced, wizard_adapt.json inside it; any other non-empty folder is refused
    assert json.loads((tmp_path / "a" / "wizard_adapt.json").read_text())["prompt"] == "turn on the stove"
    again = ["adapt", "--checkpoint", str(out), "--prompt", "turn on the stove", "--dataset", str(demos)]
    assert CliRunner().invoke(app, [*again, "--out", str(tmp_path / "a")]).exit_code == 0
    mine = tmp_path / "my-results"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep me")
    bad = CliRunner().invoke(app, [*again, "--out", str(mine)])
    assert bad.exit_code != 0 and "not an adapter folder" in bad.output and "--force" in bad.output
    assert (mine / "notes.txt").read_text() == "keep me"
    assert CliRunner().invoke(app, [*again, "--out", str(mine), "--force"]).exit_code == 0
    assert (mine / "adapter_model.safetensors").is_file() and not (mine / "notes.txt").exists()


def test_wizard_adapt_needs_only_the_metanet_and_backbone_folders(trained, tmp_path):
    """Copied alone into an empty folder (no meta-dataset), the meta-network and its backbone give
    the same adapter; another backbone is refused by name."""
    import shutil

    from safetensors.torch import load_file
    from typer.testing import CliRunner

    from wizard_core.cli import app

    built, out, _, bb_dir, _ = trained
    demos = built["demos"]["libero_goal"]
    args = ["adapt", "--prompt", "turn on the stove", "--dataset", str(demos), "--episode", "0"]
    ref = CliRunner().invoke(app, [*args, "--checkpoint", str(out), "--out", str(tmp_path / "ref")])
    assert ref.exit_code == 0, ref.output
    alone = tmp_path / "alone"
    shutil.copytree(out, alone / "metanet")
    shutil.copytree(bb_dir, alone / "backbone")
    md = Path(built["md"])
    md.rename(md.with_name(md.name + ".away"))  # the meta-dataset the checkpoint was trained on is gone
    try:
        got = CliRunner().invoke(app, [*args, "--checkpoint", str(alone / "metanet"), "--backbone",
                                       str(alone / "backbone"), "--out", str(tmp_path / "alone-out")])
    finally:
        md.with_name(md.name + ".away").rename(md)
    assert got.exit_code == 0, got.output
    a = load_file(str(tmp_path / "ref" / "adapter_model.safetensors"))
    b = load_file(str(tmp_path / "alone-out" / "adapter_model.safetensors"))
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    other = tmp_path / "other-backbone"
    shutil.copytree(bb_dir, other)
    meta = json.loads((other / "wizard_backbone.json").read_text())
    (other / "wizard_backbone.json").write_text(json.dumps({**meta, "note": "another run"}))
    bad = CliRunner().invoke(app, [*args, "--checkpoint", str(alone / "metanet"), "--backbone", str(other),
                                   "--out", str(tmp_path / "bad")])
    assert bad.exit_code != 0 and "is not the one meta-network" in bad.output


def test_dataset_level_averaging_pools_the_training_tasks_only(trained, tiny_backbone, tmp_path, monkeypatch):
    """Generation with `averaging: dataset` must not read the held-out suite's evidence."""
    from wizard_core.lora import LoraSettings
    from wizard_core.metadataset import EvidenceConfig, MetaDataset
    from wizard_core.metanet import LossConfig, MetaNetConfig
    from wizard_core.metanet.generate import run_generate
    from wizard_core.metanet.train import run_train_meta
    from wizard_core.train import TrainConfig

    built, *_, tmp = trained
    out = tmp_path / "metanet"
    run_train_meta(built["md"], "goal", out, MetaNetConfig(channels=[4, 4], block_heights=[4, 4], kernel=3, dropout=0.0,
                  scale_hidden=8), LossConfig(), TrainConfig(steps=3, batch_size=2, lr=1e-3),
                  EvidenceConfig(averaging="dataset"), progress=False)
    seen = []
    real = MetaDataset.evidence_rows
    monkeypatch.setattr(MetaDataset, "evidence_rows", lambda self, t: seen.append(t) or real(self, t))
    rep = run_generate(out, built["md"], tiny_backbone, LoraSettings(rank=RANK, alpha=RANK), tmp_path / "gen")
    assert set(rep["adapters"]) == {"libero_goal/00", "libero_goal/01"}
    assert seen and not any(t.startswith("libero_goal") for t in seen)


def test_functional_term_is_the_policys_loss_with_the_adapter_merged(trained, tiny_backbone, tmp_path):
    """The flow-matching loss through functional_call with a grid's dW equals the loss of the
    policy with that grid written as a PEFT adapter and merged; and it reaches the meta-network."""
    import copy

    from wizard_core.lora import LoraSettings, load_merged
    from wizard_core.metadataset import EvidenceConfig, MetaDataset
    from wizard_core.metanet import MetaNetConfig, MetaNetwork
    from wizard_core.metanet.functional import FunctionalTerm
    from wizard_core.metanet.generate import AdapterTemplate
    from wizard_core.metanet.targets import ResidualTarget
    from wizard_core.tokenize import detokenize

    built, *_, tmp = trained
    md = MetaDataset(built["md"])
    bb = copy.deepcopy(tiny_backbone)
    task = "libero_object/00"
    term = FunctionalTerm(bb, tmp / "demos", [task], md.plan, float(RANK), batch_size=4)
    grid = md.read_row(md.rows("goal", "train")[0])[0]
    path = AdapterTemplate(tiny_backbone.policy, LoraSettings(rank=RANK, alpha=float(RANK))).write(
        detokenize(md.plan, grid), tmp_path / "a")
    merged = load_merged(tiny_backbone.policy, path)
    merged.train()
    batch = term.bufs[task].sample(3, 4, 0, 0, 1, 4)  # the batch the term draws for step 3
    torch.manual_seed(11)  # the same flow-matching noise and times on both paths
    a = term(grid[None], [task], step=3)
    torch.manual_seed(11)
    want, _ = merged(term.pre(batch))
    torch.testing.assert_close(a.detach(), want.detach(), atol=1e-4, rtol=1e-4)
    # gradients reach the meta-network through the generated grid
    rows = md.rows("goal", "train")
    tgt = ResidualTarget.fit(torch.stack([md.read_row(r)[0] for r in rows]), md.plan, md.mask, "b")
    cfg = MetaNetConfig(channels=[4, 4], block_heights=[4, 4], kernel=3, dropout=0.0, scale_hidden=8,
                        target="residual", predict="b", decoder="linear", code_dim=4,
                        ).resolved(md.meta["embedding_width"], md.plan.total_tokens, md.plan.rank, md.plan.width)
    net = MetaNetwork(cfg)
    z = md.task_embedding(task, EvidenceConfig())
    pt, ps = net(z[None])
    term(tgt.decode(pt, ps), [task], step=0).backward()
    assert net.head.weight.grad is not None and net.head.weight.grad.abs().sum() > 0


def test_meta_training_with_the_functional_term(trained, tiny_backbone, tmp_path):
    import copy

    from wizard_core.metadataset import EvidenceConfig
    from wizard_core.metanet import LossConfig, MetaNetConfig
    from wizard_core.metanet.train import run_train_meta
    from wizard_core.train import TrainConfig

    built, *_, tmp = trained
    cfg = MetaNetConfig(channels=[4, 4], block_heights=[4, 4], kernel=3, dropout=0.0, scale_hidden=8,
                        target="residual", predict="b", decoder="linear", code_dim=4)
    with pytest.raises(ValueError, match="needs the backbone and the demos"):
        run_train_meta(built["md"], "goal", tmp_path / "x", cfg, LossConfig(functional=1.0),
                      TrainConfig(steps=2, batch_size=2, lr=1e-3), EvidenceConfig(), progress=False)
    run_train_meta(built["md"], "goal", tmp_path / "m", cfg, LossConfig(functional=1.0, functional_batch=2,
                  functional_tasks=1), TrainConfig(steps=2, batch_size=2, lr=1e-3, log_every=1), EvidenceConfig(),
                  progress=False, policy_data=(copy.deepcopy(tiny_backbone), tmp / "demos"))
    lines = (tmp_path / "m" / "curve.csv").read_text().splitlines()
    assert lines[0] == "step,loss,lr,mse,scale,cos,functional"
    assert all(float(line.split(",")[-1]) > 0 for line in lines[1:])


def test_the_inner_fold_of_shrinkage_mirrors_the_outer_fold_and_holds_no_heldout_task():
    from wizard_core.io.folds import is_heldout
    from wizard_core.metanet.shrink import inner_split

    suites = ("libero_spatial", "libero_object", "libero_10")
    train = [f"{s}/{i:02d}" for s in suites for i in range(10)]
    left_out, scored = inner_split("goal", train, 4)
    assert len({t.split("/")[0] for t in left_out}) == 1 and len(left_out) == 10  # one whole training suite
    assert len(scored) == 4 and set(scored) <= set(left_out)
    assert inner_split("goal", train, 4) == (left_out, scored)  # seeded
    four = [f"{s}/{i:02d}" for s in (*suites, "libero_goal") for i in range(10)]
    tasks_train = [t for t in four if not is_heldout("tasks", t)]
    left_out, scored = inner_split("tasks", tasks_train, 3)
    assert sorted(t.split("/")[0] for t in left_out) == sorted((*suites, "libero_goal"))  # one task of each suite
    assert len(scored) == 3 and set(scored) <= set(left_out) <= set(tasks_train)
    with pytest.raises(ValueError, match="two training suites"):
        inner_split("goal", ["libero_spatial/00", "libero_spatial/01"], 2)
    with pytest.raises(ValueError, match="no training task"):
        inner_split("tasks", ["libero_spatial/00", "libero_object/00"], 2)


def test_a_shrunk_target_decodes_between_the_mean_adapter_and_the_network():
    from wizard_core.metanet.config import MetaNetConfig
    from wizard_core.metanet.loss import ScaleStats
    from wizard_core.metanet.targets import ChunkTarget, Shrunk, target_from_state

    mask = torch.ones(3, 2, 4, dtype=torch.bool)
    mask[2, 1] = False
    stats = ScaleStats(torch.zeros(3, 2), torch.ones(3, 2))
    inner = ChunkTarget(stats, mask)
    mean = torch.randn(3, 2, 4) * mask
    pt, ps = torch.randn(1, 3, 2, 4), torch.randn(1, 3, 2)
    g = inner.decode(pt, ps)
    assert torch.allclose(Shrunk(inner, mean, 0.0).decode(pt, ps), mean.expand_as(g))
    assert torch.allclose(Shrunk(inner, mean, 1.0).decode(pt, ps), g)
    assert not Shrunk(inner, mean, 0.5, gate=0.0).decode(pt, ps).any()  # closed gate: A = B = 0, the base
    half = Shrunk(inner, mean, 0.5)
    assert torch.allclose(half.decode(pt, ps), (mean + g) / 2)
    cfg = MetaNetConfig(shrink="inner")
    back = target_from_state(cfg, {**half.state()}, mask)
    assert isinstance(back, Shrunk) and back.lam == 0.5 and torch.allclose(back.decode(pt, ps), half.decode(pt, ps))
    assert back.gate == 1.0 and target_from_state(cfg, {**Shrunk(inner, mean, 0.5, 0.0).state()}, mask).gate == 0.0
    with pytest.raises(ValueError, match="needs its shrinkage"):
        target_from_state(cfg, {**inner.state()}, mask, "m.safetensors")
    with pytest.raises(ValueError, match="shrink_grid"):
        MetaNetConfig(shrink_grid=[])
    with pytest.raises(ValueError, match="metanet.shrink must be"):
        MetaNetConfig(shrink="outer")


def test_meta_training_chooses_its_shrinkage_on_an_inner_fold(trained, tiny_backbone, tmp_path):
    """The inner fold leaves out a training suite, scores every lam on its training episodes,
    keeps the best; the checkpoint generates with that lam."""
    import copy

    from wizard_core.metadataset import EvidenceConfig, MetaDataset
    from wizard_core.metanet import LossConfig, MetaNetConfig
    from wizard_core.metanet.targets import Shrunk
    from wizard_core.metanet.train import generated_grid, load_metanet, run_train_meta
    from wizard_core.train import TrainConfig

    built, *_, tmp = trained
    cfg = MetaNetConfig(channels=[4, 4], block_heights=[4, 4], kernel=3, dropout=0.0, scale_hidden=8,
                        target="residual", decoder="linear", code_dim=4, shrink="inner", shrink_grid=[0.0, 1.0],
                        shrink_tasks=1)
    tc = TrainConfig(steps=4, batch_size=2, lr=1e-2, log_every=1)
    with pytest.raises(ValueError, match="needs the backbone and the demos"):
        run_train_meta(built["md"], "goal", tmp_path / "x", cfg, LossConfig(), tc, EvidenceConfig(), progress=False)
    out = tmp_path / "m"
    m = run_train_meta(built["md"], "goal", out, cfg, LossConfig(), tc, EvidenceConfig(), progress=False,
                       policy_data=(copy.deepcopy(tiny_backbone), tmp / "demos"))
    s = m["shrink"]
    assert s["lambda"] in (0.0, 1.0) and s["mean_error"][f"{s['lambda']:g}"] == min(s["mean_error"][k] for k in ("0", "1"))
    assert len({t.split("/")[0] for t in s["left_out"]}) == 1 and s["left_out"][0].split("/")[0] != "libero_goal"
    assert len(s["scored"]) == 1 and all(len(s["errors"][k]) == 1 for k in ("base", "0", "1"))
    assert s["errors"]["0"] != s["errors"]["1"]  # the two adapters act differently
    assert not (out / ".shrink.work").exists()
    net, target, _ = load_metanet(out)
    assert isinstance(target, Shrunk) and target.lam == s["lambda"]
    best = s["mean_error"][f"{s['lambda']:g}"]
    assert s["adapt"] == (best < s["mean_error"]["base"]) and target.gate == (1.0 if s["adapt"] else 0.0)
    md = MetaDataset(built["md"])
    ev = EvidenceConfig()
    train_tasks = json.loads((out / "config.json").read_text())["train_tasks"]
    g = generated_grid(net, target, md, "libero_goal/00", ev, train_tasks)
    g1 = generated_grid(net, target.inner, md, "libero_goal/00", ev, train_tasks)
    assert torch.allclose(g, target.gate * (target.mean + s["lambda"] * (g1 - target.mean)), atol=1e-6)


def test_wizard_serve_generates_each_prompts_adapter_from_the_evidence_video(trained, tmp_path):
    """`wizard serve --metanet --evidence`: a prompt's adapter is generated once (kept in the
    cache folder), merged, and changes the policy; the next prompt gets its own."""
    import numpy as np
    from test_adapt_video import _write

    from wizard_core.serve.policy import ServedPolicy

    _, out, _, bb_dir, _ = trained
    _write(tmp_path / "agent.mp4", 6)
    _write(tmp_path / "wrist.mp4", 6)
    served = ServedPolicy(bb_dir, metanet=out, evidence=tmp_path / "agent.mp4", wrist_evidence=tmp_path / "wrist.mp4",
                          cache_dir=tmp_path / "cache")
    assert served.metadata["mode"] == "metanet"
    rng = np.random.default_rng(0)
    obs = {"observation/image": rng.integers(0, 256, (64, 64, 3), dtype=np.uint8),
           "observation/wrist_image": rng.integers(0, 256, (64, 64, 3), dtype=np.uint8),
           "observation/state": np.zeros(8, np.float32), "prompt": "turn on the stove"}
    assert served.infer(obs)["actions"].shape[1] == 7
    first = served.policy_for("turn on the stove")
    assert served.policy_for("turn on the stove") is first  # kept, not generated again
    assert len(list((tmp_path / "cache").glob("*/adapter_model.safetensors"))) == 1
    base = dict(served.bb.policy.named_parameters())
    assert any(not torch.equal(p, base[n]) for n, p in first.named_parameters() if n in base)
    served.infer({**obs, "prompt": "open the top drawer of the cabinet"})
    assert len(list((tmp_path / "cache").glob("*/adapter_model.safetensors"))) == 2


def test_tsne_maps_of_the_evidence_and_the_metanet_latent(trained, tmp_path):
    import csv

    from wizard_core.evaluate.tsne import run_tsne
    from wizard_core.io.folds import is_heldout
    from wizard_core.metadataset import MetaDataset

    built, out, *_ = trained
    res = run_tsne(built["md"], out, "goal", tmp_path)
    md = MetaDataset(built["md"])
    rows = list(csv.DictReader((tmp_path / "tsne.csv").open()))
    assert [r["task_id"] for r in rows] == [r["task_id"] for r in md.evidence_index]
    assert {int(r["heldout"]) for r in rows if is_heldout("goal", r["task_id"])} == {1}
    assert {int(r["heldout"]) for r in rows if not is_heldout("goal", r["task_id"])} == {0}
    assert res["episodes"] == len(rows) and res["tasks"] == len({r["task_id"] for r in rows})
    net_cfg = json.loads((out / "config.json").read_text())["metanet"]
    assert res["latent"]["dim"] == net_cfg["height"] * net_cfg["width"]  # the decoder's input grid
    for name in ("z", "latent"):
        png = tmp_path / f"tsne-{name}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert -1.0 <= res[name]["task_silhouette"] <= 1.0
        assert -1.0 <= res[name]["suite_silhouette"] <= 1.0
        assert 0.0 <= res[name]["trustworthiness"] <= 1.0


def test_a_kernel_anchored_meta_network_generates_its_anchor_plus_the_learned_correction(trained, tiny_backbone, tmp_path):
    """`metanet.anchor: kernel`: the checkpoint carries the training tasks' grids and evidence; a
    held-out task's grid is its evidence-weighted anchor plus the network's output, and the
    generate stage writes it as a PEFT adapter."""
    from wizard_core.io.folds import is_heldout
    from wizard_core.lora import LoraSettings
    from wizard_core.metadataset import EvidenceConfig, MetaDataset
    from wizard_core.metanet import LossConfig, MetaNetConfig
    from wizard_core.metanet.generate import run_generate
    from wizard_core.metanet.train import generated_grid, load_metanet, run_train_meta
    from wizard_core.train import TrainConfig

    built, *_, tmp = trained
    cfg = MetaNetConfig(channels=[4, 4], block_heights=[4, 4], kernel=3, dropout=0.0, scale_hidden=8,
                        target="residual", decoder="linear", code_dim=4, anchor="kernel", bandwidth=0.5)
    out = tmp_path / "k"
    run_train_meta(built["md"], "goal", out, cfg, LossConfig(), TrainConfig(steps=6, batch_size=2, lr=1e-2, log_every=1),
                   EvidenceConfig(), progress=False)
    net, target, info = load_metanet(out)
    md = MetaDataset(built["md"])
    assert target.anchor.tasks == info["train_tasks"] and not any(is_heldout("goal", t) for t in target.anchor.tasks)
    assert target.anchor.grids.shape == (len(info["train_tasks"]), *md.mask.shape)
    ev = EvidenceConfig(noise=0.0)
    grids = {}
    for task in ("libero_goal/00", "libero_goal/01"):
        z = md.task_embedding(task, ev)[None]
        pt, _ = net(z)
        anchor = target.anchor(z)[0] * md.mask
        grids[task] = generated_grid(net, target, md, task, ev, info["train_tasks"])
        torch.testing.assert_close(grids[task], (anchor + pt[0] * target.std) * md.mask, atol=1e-6, rtol=1e-5)
        assert pt.abs().max() > 0  # the head has moved off its zero start
    assert not torch.allclose(grids["libero_goal/00"], grids["libero_goal/01"])
    rep = run_generate(out, built["md"], tiny_backbone, LoraSettings(rank=RANK, alpha=RANK), tmp_path / "gen")
    assert set(rep["adapters"]) == {"libero_goal/00", "libero_goal/01"}
