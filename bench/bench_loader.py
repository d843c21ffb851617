"""Meta-dataset loader throughput, measured side by side in this run:

  streaming   StreamingMetaDataset over the built shards (each shard opened once, rows read
              sequentially, normalised, z assembled)
  per-file    one file opened per sample: the sample's snapshot (a PEFT adapter safetensors)
              loaded and tokenized, as a loader over thousands of snapshot files would
  per-file-tokens  one pre-tokenized file opened per sample (pure file-per-sample cost)

Synthetic snapshots of the embedded default's tiny backbone (r from params, 235 tokens of
16 x 64) and synthetic embeddings; nothing is downloaded. Target: streaming >= 10x per-file.

Run: `.venv/bin/python bench/bench_loader.py [--rows N]` (part of `make bench`).
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]


def synth(tmp: Path, rows: int):
    import pyarrow as pa
    import pyarrow.parquet as pq
    from safetensors.torch import save_file

    from wizard_core.params import lora_settings
    from wizard_core.tokenize.plans import plan_for

    rank = lora_settings(ROOT / "params.yaml").rank
    plan = plan_for("tiny", rank)
    g = torch.Generator().manual_seed(0)
    suites = ["libero_spatial", "libero_object", "libero_goal", "libero_10"]
    per_task = max(1, rows // 8)
    snaps = []
    for suite in suites:
        for t in range(2):
            d = tmp / "snapshots" / suite / f"{t:02d}"
            d.mkdir(parents=True)
            entries = []
            for j in range(per_task):
                sd = {f"base_model.model.{s.key}": torch.randn(plan.expected_shape(s), generator=g) * 0.01
                      for s in plan.sides}
                name = f"step-{j:06d}.safetensors"
                save_file(sd, str(d / name))
                entries.append({"step": j, "file": name})
            (d / "index.json").write_text(json.dumps({"task_id": f"{suite}/{t:02d}", "snapshots": entries}))
        e = tmp / "emb" / suite
        e.mkdir(parents=True)
        n = 4
        save_file({"hidden": torch.randn(n, 240, 128, generator=g), "lang_mask": torch.ones(n, 48, dtype=torch.uint8)},
                  str(e / "embeddings.safetensors"))
        pq.write_table(pa.Table.from_pylist([{"row": i, "task_id": f"{suite}/{i % 2:02d}", "suite": suite,
                                              "episode_index": i, "prompt": "p", "frames": [0]} for i in range(n)]),
                       e / "index.parquet")
        (e / "meta.json").write_text(json.dumps({"layout": {"language": [0, 48], "vision": [48, 240]}}))
    return plan, snaps


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--rows", type=int, default=96)
    args = ap.parse_args()
    torch.set_num_threads(1)
    from safetensors.torch import load_file, save_file

    from wizard_core.metadataset import MetaDatasetConfig, StreamingMetaDataset, build_metadataset, list_snapshots
    from wizard_core.tokenize import normalize, tokenize

    tmp = Path(tempfile.mkdtemp(prefix="wizard-bench-loader-"))
    try:
        plan, _ = synth(tmp, args.rows)
        listed = list_snapshots(tmp / "snapshots")
        build_metadataset(plan, listed, sorted((tmp / "emb").iterdir()), tmp / "md", MetaDatasetConfig(rows_per_shard=32),
                          progress=False)
        ds = StreamingMetaDataset(tmp / "md", "goal", "train", shuffle=False)
        md = ds.md
        rows = ds.md.rows("goal", "train")
        tokdir = tmp / "per-sample"
        tokdir.mkdir()
        for r in rows:
            t, s = md.read_row(r)
            save_file({"tokens": t, "scales": s}, str(tokdir / f"{r['row']:06d}.safetensors"))
        mask = md.mask

        def streaming():
            n = 0
            for s in StreamingMetaDataset(tmp / "md", "goal", "train", shuffle=False):
                n += s["tokens"].shape[0] > 0
            return n

        def per_file():
            n = 0
            for r in rows:
                ts = tokenize(plan, load_file(r["source"]), source=r["source"])
                normalize(ts.tokens, ts.scales, mask)
                md.task_embedding(r["task_id"], ds.ev)
                n += 1
            return n

        def per_file_tokens():
            n = 0
            for r in rows:
                d = load_file(str(tokdir / f"{r['row']:06d}.safetensors"))
                normalize(d["tokens"], d["scales"], mask)
                md.task_embedding(r["task_id"], ds.ev)
                n += 1
            return n

        res = {"rows": len(rows), "tokens": plan.total_tokens, "row_bytes": plan.total_tokens * plan.rank * plan.width * 4}
        for name, fn in (("streaming", streaming), ("per_file", per_file), ("per_file_tokens", per_file_tokens)):
            fn()  # warm the page cache alike for all three
            t0 = time.perf_counter()
            n = fn()
            res[f"{name}_samples_per_s"] = n / (time.perf_counter() - t0)
        res["speedup_vs_per_file"] = res["streaming_samples_per_s"] / res["per_file_samples_per_s"]
        res["speedup_vs_per_file_tokens"] = res["streaming_samples_per_s"] / res["per_file_tokens_samples_per_s"]
        print(f"meta-dataset loader, {res['rows']} training rows of {res['row_bytes'] / 1e6:.2f} MB, 1 thread:")
        print(f"  streaming shards:               {res['streaming_samples_per_s']:8.1f} samples/s")
        print(f"  one snapshot file per sample:   {res['per_file_samples_per_s']:8.1f} samples/s "
              f"-> streaming {res['speedup_vs_per_file']:.1f}x (target >= 10x)")
        print(f"  one token file per sample:      {res['per_file_tokens_samples_per_s']:8.1f} samples/s "
              f"-> streaming {res['speedup_vs_per_file_tokens']:.1f}x")
        (ROOT / "bench" / "results").mkdir(parents=True, exist_ok=True)
        (ROOT / "bench" / "results" / "loader.json").write_text(json.dumps(res, indent=2))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
