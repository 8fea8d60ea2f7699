"""Fuzzing ``python -m experiments validate``: valid experiment files, mutated (byte flips,
deleted and duplicated lines, values of the wrong type, Latin-1 text, huge numbers), are
answered with ``ok`` or one ``invalid:`` line per file and exit code 0 or 1 — never a traceback.

The budget is :data:`CASES` generated files (derandomized, so every run tries the same ones),
checked in-process through :func:`experiments.cli.main`, then a sample of them through the
real command line.
"""

from __future__ import annotations

import contextlib
import io
import re
import subprocess
import sys
import traceback
import warnings
from pathlib import Path

from hypothesis import HealthCheck, given, settings, strategies as st

from experiments.cli import main

REPO = Path(__file__).resolve().parents[2]
#: Number of mutated files tried (the fuzzing budget).
CASES = 1000
#: Files of the budget also sent through ``python -m experiments validate`` in one call.
CLI_SAMPLE = 40
BASES = sorted((REPO / "experiments").glob("*.toml")) + [Path(__file__).parent / "good_minimal.toml"]

WRONG_VALUES = ['"text"', "true", "[1, 2]", "{ a = 1 }", "[]", "{}", "1e308", "-1", "0", "-0.0", "1e-300",
                "9" * 400, "-" + "9" * 30, "nan", "inf", "-inf", '""', "[[1, 2], [3]]", "1979-05-27", "0x7f"]
HUGE = ["1e308", "1.7976931348623157e308", "9" * 400, "1e-320", "4294967297", "18446744073709551617"]
NUMBER = re.compile(rb"(?<![\w.])-?\d+(\.\d+)?([eE][-+]?\d+)?(?![\w.])")


def base_texts() -> list[bytes]:
    """The shipped files as they are: their relative FMU path is resolved against the
    repository root, the working directory of every check below. The generated cases depend
    only on these bytes, so a clone anywhere tries the same ones."""
    return [p.read_bytes() for p in BASES]


TEXTS = base_texts()


@st.composite
def mutation(draw, data: bytes) -> bytes:
    op = draw(st.sampled_from(["flip", "delete", "duplicate", "wrong_type", "latin1", "huge", "truncate"]))
    lines = data.split(b"\n")
    if op == "flip" and data:
        i = draw(st.integers(0, len(data) - 1))
        return data[:i] + bytes([data[i] ^ draw(st.integers(1, 255))]) + data[i + 1:]
    if op == "delete" and lines:
        i = draw(st.integers(0, len(lines) - 1))
        return b"\n".join(lines[:i] + lines[i + 1:])
    if op == "duplicate" and lines:
        i = draw(st.integers(0, len(lines) - 1))
        return b"\n".join(lines[:i + 1] + lines[i:])
    if op == "wrong_type":
        assignments = [i for i, line in enumerate(lines) if b"=" in line and not line.lstrip().startswith(b"#")]
        if assignments:
            i = draw(st.sampled_from(assignments))
            key = lines[i].split(b"=", 1)[0]
            lines[i] = key + b"= " + draw(st.sampled_from(WRONG_VALUES)).encode()
            return b"\n".join(lines)
    if op == "latin1":
        i = draw(st.integers(0, len(data)))      # one Latin-1 encoded character, inserted as bytes
        return data[:i] + draw(st.sampled_from(["é", "ü", "ß", "°", "µ"])).encode("latin-1") + data[i:]
    if op == "huge":
        numbers = list(NUMBER.finditer(data))
        if numbers:
            m = draw(st.sampled_from(numbers))
            return data[:m.start()] + draw(st.sampled_from(HUGE)).encode() + data[m.end():]
    if op == "truncate" and data:
        return data[:draw(st.integers(0, len(data)))]
    return data


@st.composite
def mutated_file(draw) -> bytes:
    data = draw(st.sampled_from(TEXTS))
    for _ in range(draw(st.integers(1, 3))):
        data = draw(mutation(data))
    return data


def _validate_in_process(path: Path) -> tuple[int, str, list]:
    """``validate path`` through :func:`experiments.cli.main`: (exit code, all output, warnings)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err), \
            warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        code = main(["validate", str(path)])
    return code, out.getvalue() + err.getvalue(), caught


def _assert_one_answer(path: Path, data: bytes, code: int, text: str, caught: list) -> None:
    assert code in (0, 1), (path, code, text)
    assert not caught, [str(w.message) for w in caught]      # a warning is a second line too
    assert "Traceback" not in text, text
    lines = [line for line in text.splitlines() if line.strip()]
    assert len(lines) == 1, (text, data[:2000])
    assert lines[0].startswith("ok: " if code == 0 else "invalid: "), text


#: Values put in place of every number of every shipped file, one at a time: an integer beyond
#: any float, and a mass so small that the FMU refuses to initialize (its log must not reach
#: the terminal as a second line).
EVERY_NUMBER = ["9" * 400, "1e-300"]


def test_every_number_of_every_file_replaced_by_an_extreme_one(tmp_path, cartpole_fmu, monkeypatch):
    monkeypatch.chdir(REPO)
    path = tmp_path / "case.toml"
    cases = 0
    for data in TEXTS:
        for m in NUMBER.finditer(data):
            for value in EVERY_NUMBER:
                mutated = data[:m.start()] + value.encode() + data[m.end():]
                path.write_bytes(mutated)
                try:
                    code, text, caught = _validate_in_process(path)
                except BaseException:  # noqa: BLE001 -- the property: nothing escapes the command
                    raise AssertionError(f"validate raised\n{traceback.format_exc()}\n{mutated[:2000]!r}") from None
                _assert_one_answer(path, mutated, code, text, caught)
                cases += 1
    assert cases > 200 * len(EVERY_NUMBER)       # the shipped files hold a few hundred numbers


def test_validate_never_prints_a_traceback(tmp_path_factory, cartpole_fmu, monkeypatch):
    monkeypatch.chdir(REPO)
    folder = tmp_path_factory.mktemp("fuzz")
    seen: list[Path] = []
    outcomes = {0: 0, 1: 0}

    @settings(max_examples=CASES, deadline=None, derandomize=True, database=None,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
    @given(mutated_file())
    def check(data: bytes) -> None:
        path = folder / f"case{len(seen):04d}.toml"
        path.write_bytes(data)
        seen.append(path)
        try:
            code, text, caught = _validate_in_process(path)
        except BaseException:  # noqa: BLE001 -- the property: nothing escapes the command
            raise AssertionError(f"{path}: validate raised\n{traceback.format_exc()}\n{data[:2000]!r}") from None
        _assert_one_answer(path, data, code, text, caught)
        outcomes[code] += 1

    check()
    assert len(seen) >= CASES
    assert outcomes[1] > CASES // 4 and outcomes[0] > 0, outcomes     # the mutations reach both answers
    sample = seen[:: max(1, len(seen) // CLI_SAMPLE)][:CLI_SAMPLE]
    done = subprocess.run([sys.executable, "-m", "experiments", "validate", *map(str, sample)], cwd=REPO,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode in (0, 1)
    assert "Traceback" not in done.stderr and "Traceback" not in done.stdout
    lines = [line for line in (done.stdout + done.stderr).splitlines() if line.strip()]
    assert all(line.startswith(("ok: ", "invalid: ")) for line in lines), lines
    # one line per file, plus one per experiment name that several of the files share
    assert len(sample) <= len(lines) <= len(sample) + len(sample) // 2
