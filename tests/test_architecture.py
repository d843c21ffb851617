"""The code keeps the layering written in docs/architecture.md: a package imports only packages
on lower layers, at module or function level; the entry points the page names exist."""

from __future__ import annotations

import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "architecture.md"
sys.path.insert(0, str(ROOT / "scripts"))


def layer_table(doc: Path = DOC) -> dict[str, int]:
    """package -> layer, from the '| layer | packages | ... |' table of the page."""
    layers = {}
    for line in doc.read_text().splitlines():
        m = re.match(r"\|\s*(\d+)\s*\|([^|]*)\|", line)
        if m:
            for pkg in re.findall(r"`(\w+)`", m.group(2)):
                layers[pkg] = int(m.group(1))
    return layers


def _package(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else ""


def project_imports(root: Path) -> list[tuple[str, str, int, str]]:
    """(file, importing package, line, imported module) for every wizard_core import under root,
    one per statement line and imported package (gen_dvc's parser, which the DVC deps use too)."""
    from gen_dvc import imported_names

    out = []
    for f in sorted((root / "wizard_core").rglob("*.py")):
        module = ".".join(f.relative_to(root).with_suffix("").parts)
        seen = set()
        for line, name in imported_names(f):
            target = _package(name)
            if name.startswith("wizard_core.") and target != _package(module) and (line, target) not in seen:
                seen.add((line, target))
                out.append((str(f.relative_to(root)), _package(module), line, name))
    return out


def layering_violations(root: Path, layers: dict[str, int]) -> list[str]:
    bad = []
    for path, pkg, line, name in project_imports(root):
        target = _package(name)
        if pkg not in layers or target not in layers:
            missing = pkg if pkg not in layers else target
            bad.append(f"{path}:{line}: package {missing!r} is not in the layer table of docs/architecture.md")
        elif layers[target] >= layers[pkg]:
            bad.append(f"{path}:{line}: {pkg} (layer {layers[pkg]}) imports {name} (layer {layers[target]})")
    return bad


def test_every_package_is_placed_on_a_layer():
    layers = layer_table()
    packages = {p.stem if p.is_file() else p.name for p in (ROOT / "wizard_core").iterdir()
                if (p.is_dir() and (p / "__init__.py").exists()) or (p.suffix == ".py" and p.stem != "__init__")}
    assert packages - set(layers) == set(), "place these packages in docs/architecture.md's layer table"
    assert set(layers) - packages == set(), "the layer table names packages that do not exist"


def test_the_code_imports_only_downward():
    assert layering_violations(ROOT, layer_table()) == []


def test_an_upward_import_is_caught(tmp_path):
    """A planted function-level import from a low package to a higher one is reported."""
    for pkg in ("io", "sim"):
        (tmp_path / "wizard_core" / pkg).mkdir(parents=True)
        (tmp_path / "wizard_core" / pkg / "__init__.py").write_text("")
    (tmp_path / "wizard_core" / "__init__.py").write_text("")
    (tmp_path / "wizard_core" / "sim" / "env.py").write_text("from wizard_core.io.atomic import atomic_write_text\n")
    (tmp_path / "wizard_core" / "io" / "bad.py").write_text("def f():\n    from wizard_core.sim import env\n")
    bad = layering_violations(tmp_path, {"io": 1, "sim": 4})
    assert bad == ["wizard_core/io/bad.py:2: io (layer 1) imports wizard_core.sim (layer 4)"]
    assert layering_violations(tmp_path, {"io": 1}) == [
        "wizard_core/io/bad.py:2: package 'sim' is not in the layer table of docs/architecture.md",
        "wizard_core/sim/env.py:1: package 'sim' is not in the layer table of docs/architecture.md"]


def test_each_stage_calls_its_run_function_named_on_the_page():
    """One convention: stage X's work is `run_X` in the module the page names, and
    stages/X.py calls it (experts and snapshots share one stage file and function)."""
    section = DOC.read_text().split("## Stages and their entry points")[1]
    rows = re.findall(r"^\| ([\w, ]+) \| `([\w/]+\.py)` `(\w+)` \|$", section, re.M)
    stage_files = {f.stem for f in (ROOT / "stages").glob("*.py")} - {"__init__", "common"}
    assert {r[0].split(",")[0].strip() for r in rows} == stage_files  # every stage file has its row
    for stages, f, fn in rows:
        first = stages.split(",")[0].strip()
        assert fn == f"run_{first}", f"docs/architecture.md: stage {first}'s entry point is {fn}"
        src = (ROOT / "wizard_core" / f).read_text()
        assert re.search(rf"^def {fn}\(", src, re.M), f"docs/architecture.md names {fn} in wizard_core/{f}"
        stage_file = (ROOT / "stages" / f"{first}.py").read_text()
        module = "wizard_core." + f[:-3].replace("/", ".")
        assert re.search(rf"from {re.escape(module)} import .*\b{fn}\b", stage_file) or \
            re.search(rf"from {re.escape(module.rsplit('.', 1)[0])} import .*\b{fn}\b", stage_file), \
            f"stages/{first}.py does not import {fn} from {module}"
        assert re.search(rf"\b{fn}\(", stage_file), f"stages/{first}.py does not call {fn}"
    assert {p.stem for p in (ROOT / "stages").glob("*.py")} - {"__init__", "common"} == \
        {s.split(",")[0].strip() for s, _, _ in rows}
