"""Typed configs: params.yaml parses into every section; bad values are named in the error."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import pytest

from wizard_core.io.config import ConfigError, from_dict, load_params, load_section
from wizard_core.io.params import backbone_config, lora_settings, sim_config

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
