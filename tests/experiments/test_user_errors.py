"""Every user error is one clear line (``file: key: problem; allowed: ...``), found before
anything is computed, never a traceback."""

from __future__ import annotations

import socket
from pathlib import Path

import pytest

from experiments.cli import main
from experiments.limits import MAX_RUN_BYTES, horizon_bytes, run_bytes

GOOD = Path(__file__).parent / "good_minimal.toml"


def validate(capsys, *files) -> tuple[int, str]:
    code = main(["validate", *map(str, files)])
    captured = capsys.readouterr()
    return code, captured.err


def run(capsys, *args) -> tuple[int, str]:
    code = main(["run", "--no-progress", *map(str, args)])
    captured = capsys.readouterr()
    return code, captured.err


def variant(tmp_path: Path, name: str, old: str, new: str) -> Path:
    text = GOOD.read_text()
    assert old in text
    path = tmp_path / f"{name}.toml"
    path.write_text(text.replace(old, new, 1))
    return path


def one_message(err: str, *parts: str) -> None:
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    for part in parts:
        assert part in lines[0], lines[0]


@pytest.mark.parametrize("assignment,field,allowed", [
    ("M = -1.0", "plant.parameters.M", "0 < M (min/max"),
    ("m = 0.0", "plant.parameters.m", "0 < m (min/max"),
    ("l = 0.0", "plant.parameters.l", "0 < l (min/max"),
    ("h_int = -0.001", "plant.parameters.h_int", "0 < h_int (min/max"),
    ("J = -1e-3", "plant.parameters.J", "0.0 <= J (min/max"),
])
def test_parameters_outside_the_fmu_range_are_rejected(tmp_path, capsys, assignment, field, allowed):
    """The FMU itself refuses these values (tests/plants/test_bad_input.py); its modelDescription
    declares the same ranges, against which the file is checked on load."""
    f = variant(tmp_path, "p", 'input = "F"\n', f'input = "F"\nparameters = {{ {assignment} }}\n')
    code, err = validate(capsys, f)
    assert code == 1
    one_message(err, f"{f}: {field}: ", "outside the range the FMU declares", f"allowed: {allowed}",
                "modelDescription.xml")


def test_scenario_design_and_sweep_parameters_are_checked_too(tmp_path, capsys):
    f = variant(tmp_path, "s", "x0 = { theta = 0.05 }", "x0 = { theta = 0.05 }\nplant_parameters = { m = 0.0 }")
    one_message(validate(capsys, f)[1], "scenarios[0].plant_parameters.m: 0.0 is outside")
    f = variant(tmp_path, "d", "[constraints]", "[design.parameters]\nl = -0.5\n\n[constraints]")
    one_message(validate(capsys, f)[1], "design.parameters.l: -0.5 is outside")
    f = variant(tmp_path, "w", "[constraints]",
                "[sweep]\nkind = \"grid\"\nparameters = { \"plant.parameters.M\" = [1.0, 0.0] }\n\n[constraints]")
    one_message(validate(capsys, f)[1], "sweep.parameters.'plant.parameters.M': 0.0 is outside")
    f = variant(tmp_path, "u", "[constraints]",
                "[sweep]\nkind = \"monte-carlo\"\ndraws = 4\nparameters = { \"plant.parameters.m\" = "
                "{ uniform = [-0.1, 0.2] } }\n\n[constraints]")
    one_message(validate(capsys, f)[1], "sweep.parameters.'plant.parameters.m': -0.1 is outside")


def test_a_comm_step_of_1e_300_is_refused_with_the_memory_estimate(tmp_path, capsys):
    f = variant(tmp_path, "c", "comm_step = 0.01", "comm_step = 1e-300")
    code, err = validate(capsys, f)
    assert code == 1
    one_message(err, f"{f}: comm_step: one run would need about", "1e+300 communication samples",
                "allowed: an estimate <= 4 GiB per run")


def test_a_long_horizon_is_refused_with_the_memory_estimate(tmp_path, capsys):
    f = variant(tmp_path, "h", 'kind = "lqr"', 'kind = "mpc-osqp"\nhorizon = 10000')
    code, err = validate(capsys, f)
    assert code == 1
    # independent: the (5N + 4) x (N + 1) table of doubles that the dense build allocates
    dense = (5 * 10000 + 4) * (10000 + 1) * 8
    assert horizon_bytes(10000, 4) >= dense and horizon_bytes(10000, 4) > MAX_RUN_BYTES
    one_message(err, f"{f}: controllers[0].horizon: one run would need about", "horizon 10000")
    assert run_bytes(1.0, 0.01, 0.02, 20) < 1e7     # a usual run is far below the limit


def test_a_delay_longer_than_the_run_is_refused(tmp_path, capsys):
    f = variant(tmp_path, "dl", "comm_step = 0.01", "comm_step = 0.01\ndelay_periods = 50")
    one_message(validate(capsys, f)[1], "delay_periods: 50 periods", "allowed: 0 <= delay_periods < 50")


def test_too_many_runs_are_refused(tmp_path, capsys):
    f = variant(tmp_path, "n", "[constraints]", "[sweep]\nkind = \"monte-carlo\"\ndraws = 1000000000\n"
                "parameters = { \"plant.parameters.m\" = { uniform = [0.1, 0.2] } }\n\n[constraints]")
    one_message(validate(capsys, f)[1], "sweep: the experiment expands to 1000000000 runs",
                "allowed: at most 100000 runs")


def test_a_huge_integer_is_a_message(tmp_path, capsys):
    f = variant(tmp_path, "big", "duration = 1.0", "duration = " + "9" * 400)
    one_message(validate(capsys, f)[1], "duration: ", "too large for a float")
    f = variant(tmp_path, "bigq", "[constraints]", "[cost]\nQ = " + "9" * 400 + "\n\n[constraints]")
    one_message(validate(capsys, f)[1], "cost.Q: must be a numeric matrix")


def test_a_non_utf8_file_is_a_message(tmp_path, capsys):
    f = tmp_path / "latin1.toml"
    f.write_bytes(GOOD.read_text().replace('name = "bad"', 'name = "café"').encode("latin-1"))
    code, err = validate(capsys, f)
    assert code == 1
    one_message(err, f"{f}: <file>: not UTF-8 text (byte 0xe9 at offset", "allowed: a TOML file encoded in UTF-8")


def test_duplicate_experiment_names_are_refused_before_running(tmp_path, capsys):
    a = variant(tmp_path, "a", "[[scenarios]]", "[[scenarios]]")
    b = variant(tmp_path, "b", "[[scenarios]]", "[[scenarios]]")
    out = tmp_path / "out"
    code, err = run(capsys, a, b, "--out", out)
    assert code == 2
    one_message(err, f"{a}, {b}: name: 'bad' is used by 2 experiment files", "allowed: a name unique in the batch")
    assert not out.exists()
    code, err = validate(capsys, a, b)
    assert code == 1 and "is used by 2 experiment files" in err


def test_out_that_is_a_file_is_refused_before_running(tmp_path, capsys):
    target = tmp_path / "results.txt"
    target.write_text("not a folder")
    code, err = run(capsys, GOOD, "--out", target)
    assert code == 2
    one_message(err, f"--out: '{target}' is a file, not a directory")
    code, err = run(capsys, GOOD, "--out", target / "sub")
    assert code == 2
    one_message(err, f"is inside '{target}', which is a file")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_unreachable_and_malformed_schedulers_are_refused_at_once(tmp_path, capsys):
    port = _free_port()
    code, err = run(capsys, GOOD, "--out", tmp_path / "out", "--scheduler", f"tcp://127.0.0.1:{port}")
    assert code == 2
    one_message(err, f"--scheduler: cannot connect to 127.0.0.1:{port}", f"tried tcp://127.0.0.1:{port}",
                "allowed: the address of a running Dask scheduler")
    for bad in ("tcp://", "tcp://host-without-port", "http://127.0.0.1:8786", "tcp://127.0.0.1:99999"):
        code, err = run(capsys, GOOD, "--out", tmp_path / "out", "--scheduler", bad)
        assert code == 2
        one_message(err, f"--scheduler: {bad!r} is not")
    assert not (tmp_path / "out").exists()


def test_name_length_is_checked_on_load_and_the_longest_name_works(tmp_path, capsys, cartpole_fmu):
    long = "é" * 121                                # 242 bytes of UTF-8
    f = variant(tmp_path, "long", 'name = "bad"', f'name = "{long}"')
    code, err = validate(capsys, f)
    assert code == 1
    one_message(err, f"{f}: name: is 242 bytes long", "allowed: at most 240 bytes")
    longest = "é" * 120                             # 240 bytes: runs and gets its report
    f = variant(tmp_path, "longest", 'name = "bad"', f'name = "{longest}"')
    f.write_text(f.read_text().replace('"build/fmus/CartPole.fmu"', f'"{cartpole_fmu}"'))
    code, err = run(capsys, f, "--out", tmp_path / "out", "--jobs", "1")
    assert code == 0, err
    from reports.build import build_reports

    built = build_reports([tmp_path / "out"], tmp_path / "reports")
    assert [p.name for p in built.reports] == [f"{longest}.html"]
