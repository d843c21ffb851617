"""The DVC pipeline's wiring: dvc.yaml is what scripts/gen_dvc.py renders; every stage declares
exactly the params sections its code reads (static scan of the stage CLI and the config helpers
it calls); every profile's sections parse into their typed configs; params.yaml is the rendered
default profile."""

from __future__ import annotations

import re
import sys
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))

HELPERS = {"backbone_config": "backbone", "lora_settings": "lora", "sim_config": "sim", "workers_config": "workers"}
# code that reads params on a stage's behalf
DELEGATES = {"experts": ["wizard_core/experts/stage.py"], "snapshots": ["wizard_core/experts/stage.py"],
             "warmstart": ["wizard_core/evaluate/warmstart.py"],
             "data_efficiency": ["wizard_core/evaluate/dataeff.py", "wizard_core/evaluate/crossval.py"]}
PHASE_ONLY = {"experts": {"snapshots"}, "snapshots": set()}  # sections read only by the other phase


def sections_read(files: list[Path]) -> set[str]:
    found = set()
    for f in files:
        src = f.read_text()
        found |= set(re.findall(r'load_section\(\s*\w+\s*,\s*"(\w+)"', src))
        found |= {sec for fn, sec in HELPERS.items() if re.search(rf"\b{fn}\(", src)}
    return found


def test_dvc_yaml_is_generated_from_the_table():
    import gen_dvc

    on_disk = yaml.safe_load((ROOT / "dvc.yaml").read_text())
    assert on_disk == gen_dvc.render()


def test_each_stage_declares_exactly_the_params_it_reads():
    stages = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]
    for name, st in stages.items():
        module = st["cmd"].split("-m stages.")[1].split()[0]
        files = [ROOT / "stages" / f"{module}.py"] + [ROOT / d for d in DELEGATES.get(name, [])]
        read = sections_read(files) - PHASE_ONLY.get(name, set())
        if name == "experts":
            read -= {"snapshots"}
        if name == "sources":  # single keys: the path params whose files it fingerprints
            from wizard_core.io.sources import SOURCES

            read = {f"{sec}.{key}" for sec, key in SOURCES.values()}
        declared = set(st.get("params", []))
        assert declared == read, f"{name}: declares {sorted(declared)}, code reads {sorted(read)}"
        assert f"stages/{module}.py" in st["deps"], name


def test_outputs_live_under_artifacts_and_metrics_are_declared():
    data = yaml.safe_load((ROOT / "dvc.yaml").read_text())
    for st in data["stages"].values():
        assert all(o.startswith("artifacts/") for o in st["outs"])
    assert "artifacts/eval/goal/metrics.json" in data["metrics"]
    assert any("artifacts/metanet/goal/curve.csv" in p for p in data["plots"])


@pytest.mark.parametrize("profile", ["default", "smoke", "paper"])
def test_every_profile_validates(profile):
    from pipeline_fixtures import section_types

    from wizard_core.io.config import load_section
    from wizard_core.io.profiles import render_profile

    types = section_types()
    p = render_profile(profile, ROOT)
    assert set(p) == set(types), set(p) ^ set(types)
    for sec, cls in types.items():
        load_section(cls, sec, p)
    if profile == "paper":
        assert p["evaluate"]["init_states"] == 50 and p["backbone"]["kind"] == "pretrained"
        assert p["train_meta"]["lr"] == 1e-4 and p["train_meta"]["weight_decay"] == 0.1
        assert p["metanet"]["channels"] == [168, 128, 128, 1024]


def test_params_yaml_is_the_rendered_default_profile():
    from wizard_core.io.profiles import render_profile

    assert yaml.safe_load((ROOT / "params.yaml").read_text()) == render_profile("default", ROOT)


def test_files_behind_a_path_param_rerun_the_stages_that_read_them(tmp_path):
    """demos.root / backbone.checkpoint: the `sources` stage (always run) fingerprints the files,
    and demos / pretrain depend on its output, so new files behind an unchanged path rerun them."""
    import json
    import os

    from wizard_core.io.sources import SourceError, run_sources

    stages = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]
    assert stages["sources"].get("always_changed") is True
    assert "artifacts/sources/demos.json" in stages["demos"]["deps"]
    assert "artifacts/sources/backbone.json" in stages["pretrain"]["deps"]
    data = tmp_path / "libero_lerobot"
    (data / "meta").mkdir(parents=True)
    (data / "meta" / "info.json").write_text('{"fps": 20}')
    big = data / "videos" / "ep0.mp4"
    big.parent.mkdir()
    big.write_bytes(b"\0" * (1 << 20))
    params = {"demos": {"root": str(data)}, "backbone": {"checkpoint": None}}
    out = tmp_path / "sources"
    first = run_sources(params, out)
    assert first["backbone"] is None and first["demos"]["files"] == 2
    text, mtime = (out / "demos.json").read_text(), (out / "demos.json").stat().st_mtime_ns
    os.utime(out / "demos.json", ns=(mtime - 10**9, mtime - 10**9))
    assert run_sources(params, out) == first  # unchanged files: the same fingerprint, file untouched
    assert (out / "demos.json").stat().st_mtime_ns == mtime - 10**9
    (data / "meta" / "info.json").write_text('{"fps": 10}')  # same size, new content
    assert run_sources(params, out)["demos"]["sha256"] != first["demos"]["sha256"]
    assert (out / "demos.json").read_text() != text
    st = big.stat()
    os.utime(big, ns=(st.st_atime_ns, st.st_mtime_ns + 10**9))  # a large file: by size and mtime
    before = json.loads((out / "demos.json").read_text())["source"]["sha256"]
    assert run_sources(params, out)["demos"]["sha256"] != before
    with pytest.raises(SourceError, match="backbone.checkpoint: .*nope does not exist"):
        run_sources({"backbone": {"checkpoint": str(tmp_path / "nope")}}, out)


def test_stage_commands_run_without_an_activated_venv():
    """`.venv/bin/dvc repro` from a plain shell: the stage commands' interpreter is the project's."""
    import subprocess

    stages = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]
    assert all(st["cmd"].startswith("scripts/py -m stages.") for st in stages.values())
    r = subprocess.run(["scripts/py", "-c", "import typer, wizard_core, sys; print(sys.prefix)"], cwd=ROOT,
                       env={"PATH": "/usr/bin:/bin"}, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == str(ROOT / ".venv")


@pytest.mark.parametrize("argv, error", [
    (["stages.embed", "--suite", "libero_goal", "--backbone", "/nonexistent/bb"], "embed: BackboneError: "),
    (["stages.metadataset", "--params", "/nonexistent/params.yaml"], "metadataset: ConfigError: params file not found"),
])
def test_a_stage_names_a_user_error_instead_of_a_traceback(argv, error):
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", *argv], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 2, (r.stdout[-1000:], r.stderr[-2000:])
    assert error in r.stderr and "Traceback" not in r.stderr


def test_code_deps_are_the_import_closure_function_level_imports_included(tmp_path):
    import gen_dvc

    (tmp_path / "stages").mkdir()
    (tmp_path / "wizard_core" / "pkg").mkdir(parents=True)
    (tmp_path / "stages" / "x.py").write_text("import os\n\ndef main():\n    from wizard_core.pkg.b import f\n")
    (tmp_path / "wizard_core" / "__init__.py").write_text("")
    (tmp_path / "wizard_core" / "pkg" / "__init__.py").write_text("")
    (tmp_path / "wizard_core" / "pkg" / "b.py").write_text("from wizard_core import c\n")
    (tmp_path / "wizard_core" / "c.py").write_text("")
    (tmp_path / "wizard_core" / "unused.py").write_text("")
    assert gen_dvc.import_closure("stages/x.py", tmp_path) == [
        "stages/x.py", "wizard_core/__init__.py", "wizard_core/c.py", "wizard_core/pkg/__init__.py",
        "wizard_core/pkg/b.py"]
    # the committed dvc.yaml: every stage depends on all the project code it imports
    stages = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]
    for name, st in stages.items():
        entry = "stages/" + st["cmd"].split("-m stages.")[1].split()[0] + ".py"
        missing = set(gen_dvc.import_closure(entry)) - set(st["deps"])
        assert not missing, f"{name} imports {sorted(missing)} but does not depend on them"
    assert "wizard_core/libero/tasks.py" in stages["pretrain"]["deps"]  # the tiny vocabulary's prompts
    assert "wizard_core/tokenize/rulebooks" in stages["metadataset"]["deps"]


def test_the_committed_lock_records_the_smoke_profile():
    """dvc.lock is the smoke DAG's (what CI runs and caches): every param it records is the smoke
    profile's today, so a clone that renders the smoke profile sees only code changes."""
    from ruamel.yaml import YAML  # DVC writes YAML 1.2 ("1e-05" a float, "no" a string); PyYAML reads 1.1

    from wizard_core.io.profiles import render_profile

    smoke = render_profile("smoke", ROOT)
    lock = YAML(typ="safe").load((ROOT / "dvc.lock").read_text())["stages"]
    assert lock, "dvc.lock records no stage"
    for name, st in lock.items():
        for key, recorded in st.get("params", {}).get("params.yaml", {}).items():
            want = smoke
            for part in key.split("."):
                want = want[part]
            assert recorded == want, (f"dvc.lock's {name} recorded {key} = {recorded!r}, the smoke profile has {want!r}: "
                                      "run `make smoke` and commit dvc.lock")
