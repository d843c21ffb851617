"""The paper's ablations on one fold (`make ablations FOLD=F`, `wizard ablations --fold F`).

`sweeps/ablations.yaml` lists named grids (loss terms, support size |S|, modality, averaging).
Each grid runs as queued DVC experiments (`wizard_core/io/sweep.py`), named
`abl-<fold>-<ablation>-<i>`, reproducing `evaluate@<fold>`: meta-training, generation and the
fold's evaluation with only that point's values changed. The file's `fixed` values are set in
every experiment: the shipped file evaluates WIZARD alone (`evaluate.methods: [wizard]`), since
no ablation changes the base or the experts. The collected table reads each experiment's
`artifacts/eval/<fold>/metrics.json` from `dvc exp show`: WIZARD's offline action error on the
held-out tasks, its gain over the base relative to the expert's ((base - x) / (base - expert), of
the mean errors), and closed-loop success. Base and expert come from the experiment where it
evaluated them, else from the workspace's evaluation of the fold (`reference`). It is written to
artifacts/report/ablations/<fold>/ablations.{md,tex,csv,json}.
"""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

import yaml

from wizard_core.errors import UserError
from wizard_core.evaluate.tables import tex_tabular
from wizard_core.io.atomic import atomic_write_text
from wizard_core.io.config import ConfigError, load_params
from wizard_core.io.sweep import Sweep, make_sweep

METHOD = "wizard"


class AblationError(UserError, ValueError):
    """An experiment of the grid is missing from `dvc exp show`, or has no evaluation metrics."""

COLUMNS = ("ablation", "setting", "experiment", "action_error", "gain", "success", "base_error", "expert_error",
           "reference")


def load_ablations(fold: str, path: str | Path = "sweeps/ablations.yaml", params: str | Path = "params.yaml",
                   only: list[str] | None = None, log=print) -> list[Sweep]:
    """One Sweep per ablation of the file (or of `only`), targets with `{fold}` filled in. A grid
    that params cannot realise (an |S| above the evidence episodes recorded per task) is an error
    when named in `only`, and otherwise skipped with a line through `log`."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"ablations file not found: {path}")
    spec = yaml.safe_load(path.read_text()) or {}
    unknown = sorted(set(spec) - {"target", "jobs", "ablations", "fixed"})
    if unknown:
        raise ConfigError(f"{path}: unknown key(s) {unknown}; an ablations file has target, jobs, ablations and fixed")
    grids = spec.get("ablations")
    if not isinstance(grids, dict) or not grids:
        raise ConfigError(f"{path}: ablations must map names to grids, got {grids!r}")
    missing = sorted(set(only or []) - set(grids))
    if missing:
        raise ConfigError(f"{path}: no ablation named {missing}; the file has {sorted(grids)}")
    target = str(spec.get("target", "")).replace("{fold}", fold)
    p = load_params(params)
    sweeps = []
    for name, grid in grids.items():
        if only and name not in only:
            continue
        sw = make_sweep(f"abl-{fold}-{name}", target, spec.get("jobs", 1), grid, params, where=f"{path}: {name}",
                        fixed=spec.get("fixed"))
        why = unrealisable(sw, p)
        if why and only:
            raise ConfigError(f"{path}: ablation {name}: {why}")
        if why:
            log(f"ablations: skipping {name}: {why}")
            continue
        sweeps.append(sw)
    return sweeps


def unrealisable(sw: Sweep, p: dict) -> str | None:
    """Why some points of the sweep would repeat another's run, or None. Task-level |S| averages
    the task's first |S| evidence episodes, and each task records `demos.evidence` of them."""
    ev, dm = p.get("evidence") or {}, p.get("demos") or {}
    need, have = set(), set()
    for pt in map(sw.values, sw.points):
        if pt.get("evidence.averaging", ev.get("averaging", "task")) != "task":
            continue  # dataset-level averaging pools every episode: |S| is not read
        support = pt.get("evidence.support", ev.get("support", 1))
        recorded = pt.get("demos.evidence", dm.get("evidence", 1))
        if support > recorded:
            need.add(support)
            have.add(recorded)
    if not need:
        return None
    return (f"evidence.support {sorted(need)} exceeds demos.evidence {sorted(have)}, the evidence episodes each "
            f"task records; set demos.evidence >= {max(need)} (a new upstream)")


def setting(point: dict) -> str:
    """A point as its short label: `cos on, scale off`, `support 2`, `slice vision`."""
    def value(v):
        return ("on" if v else "off") if isinstance(v, bool) else str(v)

    return ", ".join(f"{k.split('.')[-1]} {value(v)}" for k, v in point.items())


def collect(sweeps: list[Sweep], fold: str, shown: dict[str, dict], reference: dict | None = None) -> list[dict]:
    """Rows of the table from `dvc exp show` (`wizard_core.io.sweep.exp_show`); an experiment
    that is missing or has no evaluation metrics is an error naming it. `reference`: the
    workspace's metrics.json of the fold, read for base and expert where an experiment did not
    evaluate them (none there either is an error)."""
    rows = []
    key = f"artifacts/eval/{fold}/metrics.json"
    for sw in sweeps:
        for i, point in enumerate(sw.points):
            name = f"{sw.name}-{i}"
            exp = shown.get(name)
            if exp is None:
                raise AblationError(f"ablations: experiment {name} is not in `dvc exp show` (run `wizard ablations "
                                    f"--fold {fold}` without --collect first; `dvc exp show` lists the experiments of "
                                    f"the commit checked out, so collect on the commit they ran from)")
            metrics = (exp.get("metrics") or {}).get(key)
            if not metrics or METHOD not in metrics:
                raise AblationError(f"ablations: experiment {name} has no {METHOD} row in {key}")
            w = _avg_error(metrics, METHOD)
            b, e = (_reference_error(metrics, reference, m, name, fold) for m in ("base", "expert"))
            gain = (b - w) / (b - e) if None not in (w, b, e) and b != e else None
            rows.append({"ablation": sw.name.removeprefix(f"abl-{fold}-"), "setting": setting(point), "experiment": name,
                         "action_error": w, "gain": gain, "success": metrics[METHOD].get("success", {}).get("avg"),
                         "base_error": b, "expert_error": e,
                         "reference": "experiment" if {"base", "expert"} <= set(metrics) else "workspace"})
    return rows


def workspace_reference(fold: str, log=print) -> dict | None:
    """The workspace's artifacts/eval/<fold>/metrics.json when `dvc status` finds evaluate@<fold>
    up to date, else None (with a line through `log` when the file is there but stale)."""
    from wizard_core.io.sweep import run_dvc

    path = Path("artifacts/eval") / fold / "metrics.json"
    if not path.is_file():
        return None
    try:
        status = json.loads(run_dvc(["status", f"evaluate@{fold}", "--json"], capture=True).stdout or "{}")
    except (RuntimeError, json.JSONDecodeError) as e:
        log(f"ablations: {path} is not read: its freshness could not be checked ({e})")
        return None
    if status:
        log(f"ablations: {path} is stale (`dvc status evaluate@{fold}`: {', '.join(sorted(status))} changed); "
            "base and expert are not read from it")
        return None
    return json.loads(path.read_text())


def _reference_error(metrics: dict, reference: dict | None, method: str, name: str, fold: str) -> float:
    if method in metrics:
        return _avg_error(metrics, method)
    if reference and method in reference:
        return _avg_error(reference, method)
    raise AblationError(f"ablations: experiment {name} did not evaluate {method}, and the workspace has no {method} "
                        f"up-to-date row in artifacts/eval/{fold}/metrics.json to read instead (run `make heldout-{fold}` "
                        "first)")


def _avg_error(metrics: dict, method: str) -> float | None:
    return ((metrics.get(method) or {}).get("action_error") or {}).get("avg")


def _fmt(v, pct: bool = False) -> str:
    if v is None:
        return "-"
    return f"{100 * v:.1f}%" if pct else f"{v:.3f}"


def render_md(rows: list[dict], fold: str) -> str:
    out = [f"# Ablations, fold `{fold}`", "",
           "WIZARD on the fold's held-out tasks, one experiment per row (only the setting changed). "
           "Gain: (base - WIZARD) / (base - expert) of the mean offline action errors.", "",
           "| ablation | setting | action error | gain | success | experiment |", "|---|---|---|---|---|---|"]
    for r in rows:
        out.append(f"| {r['ablation']} | {r['setting']} | {_fmt(r['action_error'])} | {_fmt(r['gain'], True)} | "
                   f"{_fmt(r['success'], True)} | {r['experiment']} |")
    if rows:
        out += ["", f"Base {_fmt(rows[0]['base_error'])}, expert {_fmt(rows[0]['expert_error'])} (offline action error)."]
    if any(r.get("reference") == "workspace" for r in rows):
        out[-1] += (" Base and expert are the workspace's evaluation of the fold, which the experiments share "
                    "(they evaluate WIZARD alone).")
    return "\n".join(out) + "\n"


def render_tex(rows: list[dict]) -> str:
    return tex_tabular(["Ablation", "Setting", "Action error", "Gain", "Success"],
                       [[r["ablation"], r["setting"], _fmt(r["action_error"]), _fmt(r["gain"], True),
                         _fmt(r["success"], True)] for r in rows], align="llccc")


def render_csv(rows: list[dict]) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=COLUMNS, lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    return buf.getvalue()


def write_outputs(rows: list[dict], fold: str, out_dir: Path) -> None:
    out_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out_dir / "ablations.json", json.dumps({"fold": fold, "rows": rows}, indent=1))
    atomic_write_text(out_dir / "ablations.md", render_md(rows, fold))
    atomic_write_text(out_dir / "ablations.tex", render_tex(rows))
    atomic_write_text(out_dir / "ablations.csv", render_csv(rows))
