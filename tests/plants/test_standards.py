"""The FMUs are standard: one variable table behind XML and C, validators pass, sources rebuild."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import fmpy
import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.validation import validate_fmu

from plants.build import build_fmu, fmi_header_dir
from plants.variables import load_table

VENV_BIN = Path(sys.executable).parent
FMUS = ["cartpole_fmu", "cartpole_fmi3_fmu", "rod_fmu"]


def _read(fmu: Path, member: str) -> str:
    with zipfile.ZipFile(fmu) as zf:
        return zf.read(member).decode("utf-8")


@pytest.mark.parametrize("fixture", FMUS)
def test_xml_and_c_enum_agree(request, fixture):
    """modelDescription.xml and the generated C header/table inside the FMU name the same variables."""
    fmu = request.getfixturevalue(fixture)
    md = read_model_description(str(fmu))
    xml = {v.name: v.valueReference for v in md.modelVariables}
    header = _read(fmu, "sources/model_variables.h")
    enum = {name: int(vr) for name, vr in re.findall(r"^\s+vr_(\w+) = (\d+),$", header, re.MULTILINE)}
    as_c = {re.sub(r"^der\((\w+)\)$", r"der_\1", name): vr for name, vr in xml.items()}
    assert enum == as_c
    # the glue's run-time table (model_variables.c) lists the names in value-reference order
    rows = re.findall(r'^\s+\{"([^"]+)", (VAR_\w+),', _read(fmu, "sources/model_variables.c"), re.MULTILINE)
    assert [name for name, _ in rows] == sorted(xml, key=xml.get)
    kinds = {"independent": "VAR_TIME", "output": "VAR_STATE", "local": "VAR_DERIVATIVE",
             "input": "VAR_INPUT", "parameter": "VAR_PARAMETER"}
    assert {name: kind for name, kind in rows} == {v.name: kinds[v.causality] for v in md.modelVariables}
    # index constants follow the XML order of states/inputs/parameters
    for prefix, causality in (("X", "output"), ("U", "input"), ("P", "parameter")):
        names = [v.name for v in md.modelVariables if v.causality == causality]
        found = dict(re.findall(rf"^\s+{prefix}_(\w+) = (\d+),$", header, re.MULTILINE))
        assert {n: int(i) for n, i in found.items()} == {n: i for i, n in enumerate(names)}


def test_cartpole_interface_is_the_promised_one(cartpole_fmu, cartpole_fmi3_fmu):
    for fmu in (cartpole_fmu, cartpole_fmi3_fmu):
        md = read_model_description(str(fmu))
        by = {c: [v.name for v in md.modelVariables if v.causality == c] for c in ("output", "input", "parameter")}
        assert by["output"] == ["x", "v", "theta", "omega"]
        assert by["input"] == ["F", "F_dist", "tau_dist"]
        assert by["parameter"] == ["M", "m", "l", "J", "b_cart", "b_pole", "g", "h_int",
                                   "x0", "v0", "theta0", "omega0"]
        start = {v.name: float(v.start) for v in md.modelVariables if v.causality == "parameter"}
        assert start == {"M": 1.0, "m": 0.1, "l": 0.5, "J": 0.0, "b_cart": 0.0, "b_pole": 0.0, "g": 9.81,
                         "h_int": 1e-3, "x0": 0.0, "v0": 0.0, "theta0": 0.0, "omega0": 0.0}
        assert md.modelExchange.modelIdentifier == md.coSimulation.modelIdentifier == "CartPole"
        # fmpy 0.3 reads only the FMI 2 spelling (providesDirectionalDerivative): check the XML text
        attribute = "providesDirectionalDerivative" + ("s" if md.fmiVersion.startswith("3") else "")
        assert _read(fmu, "modelDescription.xml").count(f'{attribute}="true"') == 2
        assert [d.variable.name for d in md.derivatives] == ["der(x)", "der(v)", "der(theta)", "der(omega)"]


def test_guid_follows_the_table(tmp_path):
    """Same table -> same GUID; a changed start value -> a different GUID."""
    rod = Path(__file__).resolve().parents[1] / "fixtures" / "rod"
    first = load_table(rod / "model.toml").guid()
    assert load_table(rod / "model.toml").guid() == first
    shutil.copytree(rod, tmp_path / "rod")
    toml = tmp_path / "rod" / "model.toml"
    toml.write_text(toml.read_text().replace("start = 0.1", "start = 0.2"))
    assert load_table(toml).guid() != first


@pytest.mark.parametrize("fixture", FMUS)
def test_fmpy_validate(request, fixture):
    fmu = request.getfixturevalue(fixture)
    assert validate_fmu(str(fmu)) == []
    result = subprocess.run([str(VENV_BIN / "fmpy"), "validate", str(fmu)], capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "No problems found." in result.stdout


@pytest.mark.parametrize("fixture, version", [("cartpole_fmu", "2.0"), ("cartpole_fmi3_fmu", "3.0"),
                                              ("rod_fmu", "2.0")])
def test_fmutool_check(request, fixture, version):
    fmu = request.getfixturevalue(fixture)
    result = subprocess.run([str(VENV_BIN / "fmutool"), "-input", str(fmu), "-check"], capture_output=True,
                            text=True)
    output = result.stdout + result.stderr
    assert result.returncode == 0, output
    assert f"compliant with FMI-{version}" in output, output
    assert f"No semantic error against the FMI-{version[0]} standard" in output, output
    assert not re.search(r"^(ERROR|WARNING)", output, re.MULTILINE), output


@pytest.mark.parametrize("fixture", ["cartpole_fmu", "cartpole_fmi3_fmu"])
@pytest.mark.parametrize("std", ["c99", "c11"])
def test_shipped_sources_compile_warning_free(request, tmp_path, fixture, std):
    """sources/ alone (plus the standard FMI headers) builds with -Wall -Wextra -Werror -pedantic -Wshadow."""
    fmu = request.getfixturevalue(fixture)
    with zipfile.ZipFile(fmu) as zf:
        zf.extractall(tmp_path)
    sources = tmp_path / "sources"
    c_files = sorted(str(p) for p in sources.glob("*.c"))
    command = ["gcc", f"-std={std}", "-O2", "-fPIC", "-shared", "-Wall", "-Wextra", "-Werror", "-pedantic",
               "-Wshadow", f"-I{sources}", f"-I{fmi_header_dir()}", *c_files, "-o", str(tmp_path / "x.so"), "-lm"]
    result = subprocess.run(command, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr


def test_build_treats_warnings_as_errors(tmp_path):
    """A model with an unused variable does not build."""
    rod = Path(__file__).resolve().parents[1] / "fixtures" / "rod"
    shutil.copytree(rod, tmp_path / "rod")
    model = tmp_path / "rod" / "model.c"
    model.write_text(model.read_text().replace("    dx[X_s] = x[X_s_dot];", "    double unused;\n    dx[X_s] = x[X_s_dot];"))
    with pytest.raises(RuntimeError, match="unused"):
        build_fmu(tmp_path / "rod", tmp_path / "out", 2)


@pytest.mark.parametrize("fixture", ["cartpole_fmu", "cartpole_fmi3_fmu"])
def test_fmpy_compile_rebuilds_from_sources(request, tmp_path, monkeypatch, fixture):
    """`fmpy compile` (CMake, all warnings as errors) rebuilds the binary from sources/; same results."""
    from fmpy.build import build_platform_binary

    fmu = request.getfixturevalue(fixture)
    unzipdir = tmp_path / "fmu"
    with zipfile.ZipFile(fmu) as zf:
        zf.extractall(unzipdir)
    shutil.rmtree(unzipdir / "binaries")
    monkeypatch.setenv("PATH", f"{VENV_BIN}{os.pathsep}{os.environ['PATH']}")
    (tmp_path / "cmake").mkdir()
    build_platform_binary(unzipdir, build_dir=tmp_path / "cmake", all_warnings=True,
                          cmake_options={"CMAKE_C_FLAGS:STRING": "-Werror"})
    start = {"theta": 0.3, "F": 0.5}
    rebuilt = fmpy.simulate_fmu(str(unzipdir), stop_time=1.0, output_interval=0.05, start_values=start)
    original = fmpy.simulate_fmu(str(fmu), stop_time=1.0, output_interval=0.05, start_values=start)
    np.testing.assert_allclose(rebuilt["theta"], original["theta"], rtol=1e-12, atol=1e-14)


def test_command_line_builds_both_fmus(tmp_path, capsys):
    from plants.__main__ import main

    assert main(["build", "--out", str(tmp_path)]) == 0
    assert sorted(p.name for p in tmp_path.glob("*.fmu")) == ["CartPole-fmi3.fmu", "CartPole.fmu"]
    assert read_model_description(str(tmp_path / "CartPole-fmi3.fmu")).fmiVersion == "3.0"
    assert main(["build", "--out", str(tmp_path), "--plant", str(tmp_path / "nowhere")]) == 1
    assert "does not exist" in capsys.readouterr().err


@pytest.mark.parametrize("fixture", ["cs2", "cs3"])
def test_initial_state_parameters_set_the_states_not_given(request, fixture):
    """x0, v0, theta0, omega0 are the initial state of the states whose start value was not set;
    a set start value wins. The trajectory from theta0 equals the one from theta's start value."""
    fmu = request.getfixturevalue(fixture)
    fmu.configure({"theta0": 0.2, "x0": 0.7}, x=None)
    assert fmu.get(["x", "v", "theta", "omega"]).tolist() == [0.7, 0.0, 0.2, 0.0]
    for k in range(20):
        fmu.fmu.doStep(k * 0.01, 0.01)
    by_parameter = fmu.get(["x", "v", "theta", "omega"])
    fmu.configure({"theta0": 0.2, "x0": 0.7}, x=[0.7, 0.0, 0.25, 0.0])  # the start values win
    assert fmu.get(["theta"]).tolist() == [0.25]
    fmu.configure({}, x=[0.7, 0.0, 0.2, 0.0])
    for k in range(20):
        fmu.fmu.doStep(k * 0.01, 0.01)
    np.testing.assert_array_equal(fmu.get(["x", "v", "theta", "omega"]), by_parameter)
