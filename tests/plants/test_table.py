"""The variable table loader rejects malformed tables with a message naming file and field."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from plants.codegen import base_units, c_header, model_description
from plants.variables import load_table

ROD = Path(__file__).resolve().parents[1] / "fixtures" / "rod"


@pytest.fixture
def rod_copy(tmp_path) -> Path:
    shutil.copytree(ROD, tmp_path / "rod")
    return tmp_path / "rod" / "model.toml"


@pytest.mark.parametrize("old, new, message", [
    ('name = "s_dot"', 'name = "s dot"', "'name' must be a C identifier"),
    ('name = "rod_mass"', 'name = "s"', "duplicates ['s']"),
    ('start = 1e-3', 'start = -1e-3', "start = -0.001 is outside its bounds"),
    ('depends = ["s_dot"]', 'depends = ["rod_mass"]', "'depends' names ['rod_mass']"),
    ('integration_step = "h_int"', 'integration_step = "dt"', "'integration_step' must name a parameter"),
    ('sources = ["model.c"]', 'sources = ["missing.c"]', "source 'missing.c' not found"),
    ('unit = "kg"', 'unit = "kg"\ncolour = "red"', "unknown field(s) ['colour']"),
])
def test_malformed_table_is_rejected(rod_copy, old, new, message):
    text = rod_copy.read_text()
    assert old in text
    rod_copy.write_text(text.replace(old, new, 1))
    with pytest.raises(ValueError) as info:
        load_table(rod_copy)
    assert str(rod_copy) in str(info.value) and message in str(info.value)


def test_missing_table_is_rejected(tmp_path):
    with pytest.raises(ValueError, match="does not exist"):
        load_table(tmp_path / "model.toml")


def test_value_references_follow_the_documented_order():
    table = load_table(ROD / "model.toml")
    assert list(table.value_references()) == [
        "time", "s", "s_dot", "phi", "phi_dot", "der(s)", "der(s_dot)", "der(phi)", "der(phi_dot)",
        "u", "u_dist", "cart_mass", "rod_mass", "rod_length", "h_int"]
    assert "#define MODEL_HAS_JACOBIAN 0" in c_header(table)
    with pytest.raises(ValueError, match="fmi_version must be 2 or 3"):
        model_description(table, 1)


@pytest.mark.parametrize("unit, expected", [
    ("N.m.s/rad", {"kg": 1, "m": 2, "s": -1, "rad": -1}),
    ("m/s2", {"m": 1, "s": -2}),
    ("kg.m2", {"kg": 1, "m": 2}),
    ("N", {"kg": 1, "m": 1, "s": -2}),
])
def test_base_units(unit, expected):
    assert base_units(unit) == expected


def test_unknown_unit_is_rejected():
    with pytest.raises(ValueError, match="cannot read 'furlong'"):
        base_units("furlong/s")


def _sampled(**model):
    base = {"identifier": "Ctl", "kind": "sampled", "sources": ["model.c"], "sample_period": "dt"}
    base.update(model)
    return base


@pytest.mark.parametrize("model, groups, message", [
    (_sampled(), {"parameters": [{"name": "dt", "start": 0.02, "min": 0.0, "min_exclusive": True}]},
     "needs at least one [[outputs]]"),
    (_sampled(kind="discrete"), {}, "field 'kind' is 'discrete'; allowed: continuous, sampled"),
    (_sampled(), {"states": [{"name": "x", "start": 0.0}], "outputs": [{"name": "F", "start": 0.0}]},
     "a sampled model has no [[states]]"),
    (_sampled(), {"outputs": [{"name": "F", "start": 0.0}], "parameters": [{"name": "dt", "start": 0.02}]},
     "'sample_period' must name a parameter with min = 0"),
    (_sampled(), {"outputs": [{"name": "F", "start": 0.0}],
                  "parameters": [{"name": "dt", "start": 0.02, "min": 0.0, "min_exclusive": True},
                                 {"name": "K[2]", "start": 1.0}, {"name": "K[1]", "start": 1.0}]},
     "parameter array 'K' must list its elements from [1] on"),
    (_sampled(integration_step="dt"), {"outputs": [{"name": "F", "start": 0.0}],
                                       "parameters": [{"name": "dt", "start": 0.02, "min": 0.0, "min_exclusive": True}]},
     "'integration_step' applies to continuous models only"),
])
def test_malformed_sampled_table_is_rejected(model, groups, message):
    from plants.variables import make_table

    with pytest.raises(ValueError) as info:
        make_table("controller table", model, groups, ROD)
    assert str(info.value).startswith("controller table: ") and message in str(info.value), str(info.value)


def test_sampled_table_generates_array_constants():
    from plants.variables import make_table

    table = make_table("t", _sampled(), {
        "inputs": [{"name": "x", "start": 0.0}], "outputs": [{"name": "F", "start": 0.0}],
        "discrete": [{"name": "q[1]", "start": 0.0}, {"name": "q[2]", "start": 0.0}],
        "parameters": [{"name": "dt", "start": 0.02, "min": 0.0, "min_exclusive": True},
                       {"name": "K[1]", "start": 1.0}, {"name": "K[2]", "start": 2.0}]}, ROD, constants={"NX": 2})
    header = c_header(table)
    for line in ("#define MODEL_KIND MODEL_KIND_SAMPLED", "#define P_K 1", "#define N_P_K 2", "#define Z_q 0",
                 "#define NX 2", "#define P_SAMPLE_PERIOD P_dt", "    vr_K_2 = 7,"):
        assert line in header, line
    assert list(table.value_references()) == ["time", "x", "F", "q[1]", "q[2]", "dt", "K[1]", "K[2]"]
    xml = model_description(table, 2)
    assert 'causality="output" variability="discrete" initial="calculated"' in xml and "<ModelExchange" not in xml
