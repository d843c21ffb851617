"""Embeddings (prefix encoder), the tokenized meta-dataset and its streaming loader, built from
synthetic demos and snapshots; fold isolation; clear errors on bad input."""

from __future__ import annotations

import json

import pytest
import torch
from pipeline_fixtures import build_all, make_snapshots


@pytest.fixture(scope="module")
def built(tmp_path_factory, tiny_backbone):
    return build_all(tmp_path_factory.mktemp("pipe"), tiny_backbone)


def test_embeddings_layout_and_only_evidence(built, tiny_backbone, small_cfg):
    from wizard_core.data.splits import read_splits
    from wizard_core.embed.stage import load_embeddings

    h, rows, meta = load_embeddings(built["emb"]["libero_goal"])
    L = small_cfg.tokenizer_max_length
    n_img = (small_cfg.image_size // small_cfg.tiny.patch_size) ** 2
    assert meta["layout"] == {"language": [0, L], "vision": [L, L + 2 * 2 * n_img]}
    assert h.shape == (len(rows), L + 4 * n_img, small_cfg.tiny.vlm_width)
    splits = read_splits(built["demos"]["libero_goal"])
    for r in rows:  # only evidence episodes are embedded: never heldout, never train
        assert splits["tasks"][r["task_id"]][str(r["episode_index"])] == "evidence"
    assert len(rows) == 2 * 2


def test_encoder_ignores_state_and_sees_frames(built, tiny_backbone):
    from wizard_core.embed.encoder import PrefixEncoder

    enc = PrefixEncoder(tiny_backbone)
    img = torch.rand(1, 3, 32, 32)
    a, _, L = enc.encode(["turn on the stove"], [img])
    b, _, _ = enc.encode(["turn on the stove"], [img])
    c, _, _ = enc.encode(["turn on the stove"], [torch.rand(1, 3, 32, 32)])
    assert torch.equal(a, b) and not torch.allclose(a[:, L:], c[:, L:])


def test_metadataset_contents(built):
    from wizard_core.metadataset import MetaDataset
    from wizard_core.tokenize import detokenize

    md = MetaDataset(built["md"])
    assert md.meta["rows"] == 5 * 3 and md.meta["shards"] == 4  # 5 tasks x 3 snapshots, 4 per shard
    assert md.plan.total_tokens == built["plan"].total_tokens
    row = md.index[0]
    tokens, scales = md.read_row(row)
    from safetensors.torch import load_file

    original = load_file(row["source"])
    back = detokenize(md.plan, tokens)
    assert set(back) == set(original) and all(torch.equal(back[k], original[k]) for k in original)
    # goal/00 is held out by the goal fold only (the tasks fold holds out goal/01 and goal/09)
    assert row["task_id"] == "libero_goal/00"
    assert row["split"] == "heldout:goal" and row["train_folds"] == ["spatial", "object", "10", "tasks"]
    idx = json.loads((built["md"] / "index.json").read_text())
    assert idx["weight_map"]["row-000000"] == row["shard"]
    crit = md.criterion("goal")
    assert crit["criterion"].shape == md.mask.shape
    assert crit["criterion"][md.mask].mean().item() == pytest.approx(1.0, rel=1e-3)


def test_folds_never_leak_heldout_rows(built):
    from wizard_core.metadataset import MetaDataset, StreamingMetaDataset

    for fold, suite in (("goal", "libero_goal"), ("object", "libero_object")):
        train = list(StreamingMetaDataset(built["md"], fold, "train"))
        held = list(StreamingMetaDataset(built["md"], fold, "heldout"))
        assert train and held
        assert all(not s["task_id"].startswith(suite) for s in train)
        assert all(s["task_id"].startswith(suite) for s in held)
        assert len(train) + len(held) == 15
    # the tasks fold: of the fixture's tasks it holds out spatial/00 and goal/01, from every stream
    train = {s["task_id"] for s in StreamingMetaDataset(built["md"], "tasks", "train")}
    held = {s["task_id"] for s in StreamingMetaDataset(built["md"], "tasks", "heldout")}
    assert held == {"libero_spatial/00", "libero_goal/01"}
    assert train == {"libero_goal/00", "libero_object/00", "libero_object/01"}
    md = MetaDataset(built["md"])
    assert {r["task_id"] for r in md.index if "tasks" in r["split"]} == held
    assert md.criterion("tasks")["criterion"].shape == md.mask.shape


def test_criterion_uses_training_rows_only(built):
    from safetensors import safe_open

    with safe_open(str(built["md"] / "criterion-goal.safetensors"), "pt") as f:
        assert f.metadata()["train_rows"] == str(3 * 3)  # object (2 tasks) + spatial (1), 3 each


def test_worker_sharding_covers_each_row_once(built):
    from torch.utils.data import DataLoader

    from wizard_core.metadataset import StreamingMetaDataset, collate

    ds = StreamingMetaDataset(built["md"], "goal", "train", seed=3)
    rows = []
    for b in DataLoader(ds, batch_size=2, num_workers=2, collate_fn=collate):
        rows += b["row"]
    assert sorted(rows) == sorted(r["row"] for r in ds.md.rows("goal", "train"))
    a = StreamingMetaDataset(built["md"], "goal", "train", rank=0, world=2)
    b = StreamingMetaDataset(built["md"], "goal", "train", rank=1, world=2)
    ra, rb = {s["row"] for s in a}, {s["row"] for s in b}
    assert not ra & rb and len(ra | rb) == len(ds)


def test_sample_contents_and_evidence_options(built):
    from wizard_core.metadataset import EvidenceConfig, MetaDataset, StreamingMetaDataset

    md = MetaDataset(built["md"])
    lay = md.meta["embedding_layout"]
    s = next(iter(StreamingMetaDataset(built["md"], "goal", "heldout")))
    assert s["tokens"].shape == md.mask.shape and not s["tokens"][~md.mask].any()
    valid = s["tokens"][md.mask]
    assert abs(valid.mean().item()) < 0.1 and valid.std().item() == pytest.approx(1.0, rel=0.1)
    lang = StreamingMetaDataset(built["md"], "goal", "heldout", EvidenceConfig(slice="language"))
    assert next(iter(lang))["z"].shape[0] == lay["language"][1]
    vis = StreamingMetaDataset(built["md"], "goal", "heldout", EvidenceConfig(slice="vision"))
    assert next(iter(vis))["z"].shape[0] == lay["vision"][1] - lay["vision"][0]
    z1 = md.task_embedding("libero_goal/00", EvidenceConfig(averaging="dataset"))
    z2 = md.task_embedding("libero_goal/01", EvidenceConfig(averaging="dataset"))
    assert torch.equal(z1, z2)
    n = len(md.evidence_rows("libero_goal/00"))  # |S| = n averages all of them; more is an error, not a clamp
    assert torch.allclose(md.task_embedding("libero_goal/00", EvidenceConfig(support=n)),
                          md.evidence[md.evidence_rows("libero_goal/00")].mean(0))
    with pytest.raises(ValueError, match=f"support is {n + 1} but task libero_goal/00 has {n} evidence"):
        md.task_embedding("libero_goal/00", EvidenceConfig(support=n + 1))
    with pytest.raises(ValueError, match="evidence.slice must be one of"):
        EvidenceConfig(slice="audio")


def test_corrupted_shard_is_named_and_nan_snapshot_rejected(built, tmp_path, tiny_backbone):
    import shutil

    from safetensors.torch import load_file, save_file

    from wizard_core.metadataset import MetaDataError, MetaDataset, MetaDatasetConfig, build_metadataset, list_snapshots
    from wizard_core.tokenize import TokenizeError

    copy = tmp_path / "md"
    shutil.copytree(built["md"], copy)
    shard = copy / MetaDataset(copy).index[0]["shard"]
    shard.write_bytes(shard.read_bytes()[:1000])  # truncate
    with pytest.raises(MetaDataError, match=shard.name):
        MetaDataset(copy).read_row(MetaDataset(copy).index[0])

    snaps = make_snapshots(tmp_path / "snaps", tiny_backbone.policy, n_per_task=1)
    listed = list_snapshots(snaps)
    bad = load_file(listed[0]["file"])
    k = next(iter(bad))
    bad[k][0, 0] = float("nan")
    save_file(bad, listed[0]["file"])
    out = tmp_path / "md2"
    out.mkdir()
    (out / "keep.txt").write_text("previous artifact")
    with pytest.raises(TokenizeError, match=r"step-000010.safetensors.*NaN"):
        build_metadataset(built["plan"], listed, list(built["emb"].values()), out,
                          MetaDatasetConfig(rows_per_shard=4), progress=False)
    assert (out / "keep.txt").read_text() == "previous artifact"  # nothing already written is lost
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".md2")]  # no temp left behind


def test_leftover_folders_never_reach_the_meta_dataset(tmp_path, tiny_backbone):
    """A killed stage's `.tmp` folder or a user's copy beside the suites is not read as a task."""
    import shutil

    from wizard_core.metadataset import list_snapshots
    from wizard_core.tokenize import TokenizeError

    snaps = make_snapshots(tmp_path / "snaps", tiny_backbone.policy, n_per_task=1)
    before = list_snapshots(snaps)
    suite = next(p for p in snaps.iterdir() if p.is_dir())
    task = next(p for p in suite.iterdir() if p.is_dir())
    shutil.copytree(suite, snaps / f".{suite.name}.new-x.tmp")
    shutil.copytree(task, suite / f"{task.name}-copy")
    assert list_snapshots(snaps) == before
    shutil.copytree(task, suite / "99")  # a folder whose index names another task
    with pytest.raises(TokenizeError, match=r"records task .* but lies under"):
        list_snapshots(snaps)
