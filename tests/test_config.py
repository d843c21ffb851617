"""Typed configs: params.yaml parses into every section; bad values are named in the error."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import pytest

from wizard_core.io.config import ConfigError, from_dict, load_params, load_section
from wizard_core.params import backbone_config, lora_settings, sim_config

ROOT = Path(__file__).resolve().parents[1]


def test_params_yaml_sections_parse():
    p = load_params(ROOT / "params.yaml")
    assert backbone_config(p).kind == "tiny"
    assert lora_settings(p).rank == 16
    assert sim_config(p).msaa is False


@dataclass
class Inner:
    a: int = 1


@dataclass
class Outer:
    x: float = 0.5
    name: str = "n"
    inner: Inner = field(default_factory=Inner)


def test_unknown_key_is_named():
    with pytest.raises(ConfigError, match=r"sec\.inner.*unknown key.*'b'"):
        from_dict(Outer, {"inner": {"b": 2}}, where="sec")


def test_wrong_type_is_named():
    with pytest.raises(ConfigError, match=r"sec\.x: expected a number, got 'fast'"):
        from_dict(Outer, {"x": "fast"}, where="sec")


def test_int_accepted_as_float_and_nested():
    o = from_dict(Outer, {"x": 2, "inner": {"a": 3}})
    assert o.x == 2.0 and isinstance(o.x, float) and o.inner.a == 3


def test_missing_section_and_file(tmp_path):
    with pytest.raises(ConfigError, match="params file not found"):
        load_params(tmp_path / "nope.yaml")
    f = tmp_path / "p.yaml"
    f.write_text("backbone: {}\n")
    with pytest.raises(ConfigError, match="missing section 'sim'"):
        load_section(Outer, "sim", f)


def test_unknown_backbone_kind_is_named():
    with pytest.raises(ConfigError, match=r"backbone.kind must be one of .*got 'huge'"):
        backbone_config({"backbone": {"kind": "huge"}})


def test_bad_sim_camera_is_named():
    with pytest.raises(ConfigError, match="frontview"):
        sim_config({"sim": {"cameras": ["frontview"]}})


def test_the_frame_size_and_start_noise_have_one_owner():
    """The demos and evaluate sections set the frame size and start noise; under `sim` they
    would do nothing, so they are an error naming the key to set instead."""
    with pytest.raises(ConfigError, match=r"sim.image_size is not read: set demos.image_size"):
        sim_config({"sim": {"image_size": 128}})
    with pytest.raises(ConfigError, match=r"sim.init_noise is not read: set demos.init_noise"):
        sim_config({"sim": {"init_noise": 0.01}})
    from wizard_core.io.profiles import render_profile

    for name in ("default", "smoke", "paper", "closed-loop"):
        sim_config(render_profile(name, Path(__file__).resolve().parents[1]))  # every profile loads


def test_unknown_sections_and_untyped_mappings_are_named(tmp_path):
    import yaml

    from wizard_core.io.config import SECTIONS, ConfigError, from_dict, load_params
    from wizard_core.sim.demos import DemosConfig

    default = yaml.safe_load((Path(__file__).parents[1] / "profiles" / "default.yaml").read_text())
    assert set(default) == set(SECTIONS)  # the known sections are exactly the default profile's
    p = tmp_path / "params.yaml"
    p.write_text(yaml.safe_dump({**default, "metanett": {"dropout": 0.2}}))
    with pytest.raises(ConfigError, match=r"params.yaml: unknown section\(s\) \['metanett'\]"):
        load_params(p)
    with pytest.raises(ConfigError, match=r"demos.tasks_by_suite: expected a mapping, got \[1, 2\]"):
        from_dict(DemosConfig, {"tasks_by_suite": [1, 2]}, where="demos")
    with pytest.raises(ConfigError, match=r"unknown suite\(s\) \['libero_9'\]"):
        from_dict(DemosConfig, {"tasks_by_suite": {"libero_9": [1]}}, where="demos")
    with pytest.raises(ConfigError, match=r"demos.tasks_by_suite\['libero_90'\]\[0\]: expected an integer"):
        from_dict(DemosConfig, {"tasks_by_suite": {"libero_90": ["a"]}}, where="demos")
    with pytest.raises(ConfigError, match=r"demos.episodes_by_suite\['libero_90'\]: expected an integer"):
        from_dict(DemosConfig, {"episodes_by_suite": {"libero_90": "3"}}, where="demos")


def test_a_hand_edited_params_file_is_not_overwritten(tmp_path):
    import shutil

    from wizard_core.io.config import ConfigError
    from wizard_core.io.profiles import use_profile

    shutil.copytree(Path(__file__).parents[1] / "profiles", tmp_path / "profiles")
    assert use_profile("default", tmp_path) is True
    assert use_profile("smoke", tmp_path) is True  # an untouched rendering is replaced freely
    p = tmp_path / "params.yaml"
    edited = p.read_text().replace("seed: 0", "seed: 7", 1)
    p.write_text(edited)
    with pytest.raises(ConfigError, match="edited by hand"):
        use_profile("default", tmp_path)
    assert p.read_text() == edited
    assert use_profile("default", tmp_path, force=True) is True
    assert (tmp_path / "params.yaml.bak").read_text() == edited


def test_the_default_profile_sets_every_field_so_no_dataclass_default_reaches_a_stage():
    """One source for every value the pipeline runs with: the profiles (each deep-merged over the
    default one). The default profile sets every field of every section's config, so a
    dataclass default can only matter to direct library use, never to a stage."""
    from dataclasses import fields, is_dataclass

    from pipeline_fixtures import section_types

    from wizard_core.io.profiles import render_profile
    from wizard_core.params import STAGE_OWNED_SIM_KEYS

    def unset(cls, data: dict, where: str) -> list[str]:
        out = []
        for f in fields(cls):
            if where == "sim" and f.name in STAGE_OWNED_SIM_KEYS:
                continue  # set by the demos and evaluate sections (an error under sim)
            if f.name not in data:
                out.append(f"{where}.{f.name}")
            elif is_dataclass(inner := getattr(cls(), f.name)):  # a nested section (`train`)
                out += unset(type(inner), data[f.name], f"{where}.{f.name}")
        return out

    p = render_profile("default", ROOT)
    missing = [k for sec, cls in section_types().items() for k in unset(cls, p[sec] or {}, sec)]
    assert not missing, f"profiles/default.yaml does not set {missing}"


def test_the_closed_loop_profile_changes_only_the_pretraining_corpus():
    from wizard_core.io.profiles import render_profile

    root = Path(__file__).resolve().parents[1]
    default, cl = render_profile("default", root), render_profile("closed-loop", root)
    assert {k for k in default if default[k] != cl[k]} == {"demos"}
    changed = {k for k in default["demos"] if default["demos"][k] != cl["demos"][k]}
    assert changed == {"tasks_by_suite", "episodes_by_suite"}
    corpus = cl["demos"]["tasks_by_suite"]["libero_90"]
    assert len(set(corpus)) == 24 and set(default["demos"]["tasks_by_suite"]["libero_90"]) < set(corpus)
    assert cl["demos"]["episodes_by_suite"] == {"libero_90": 6}
