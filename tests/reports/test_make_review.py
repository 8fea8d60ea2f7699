"""``make review BASE=HEAD`` on a clean tree: a fresh clone of this repository's HEAD, a small
experiment file (``EXPERIMENTS``) instead of the shipped ones, the test's own virtual
environment (``VENV``) for both sides.

The first run builds BASE's worktree under ``build/review/<sha>/`` (its FMUs, kernels and
results) and the working tree's results, compares them and exits 0; the second takes every
run of both sides from their caches.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]

SMALL_TOML = """\
name = "review_small"
question = "Do LQR and MPC balance a small tilt?"
duration = 1.0
control_period = 0.02
comm_step = 0.01
seeds = [0, 1]

[plant]
fmu = "build/fmus/CartPole.fmu"
states = ["x", "v", "theta", "omega"]
input = "F"

[constraints]
force = 20.0

[cost]
Q = [4.0, 0.25, 100.0, 1.0]
R = 0.0025

[requirements]
success = true
u_peak = { max = 20.0 }
objective = "effort_u2"

[[controllers]]
name = "LQR"
kind = "lqr"

[[controllers]]
name = "MPC"
kind = "mpc-active-set"
horizon = 10

[[scenarios]]
name = "tilt 0.05 rad"
x0 = { theta = 0.05 }
noise = { x = 0.0005, theta = 0.0005 }
"""

#: The summary line ``python -m experiments run`` prints on stderr: "4 runs: 0 cached, 4 run, 0 failed in 1.2 s".
SUMMARY = re.compile(r"(\d+) runs: (\d+) cached, (\d+) run, (\d+) failed")


@pytest.fixture()
def clean_clone(tmp_path) -> Path:
    """A clone of HEAD, its pyproject.toml dated back so that make reuses this test's venv."""
    if shutil.which("make") is None or shutil.which("git") is None:
        pytest.skip("make and git are needed")
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=REPO, capture_output=True, text=True, check=True).stdout
    clone = tmp_path / "clone"
    subprocess.run(["git", "clone", "--quiet", "--shared", "--no-checkout", str(REPO), str(clone)], check=True)
    subprocess.run(["git", "checkout", "--quiet", "--detach", head.strip()], cwd=clone, check=True)
    stamp = Path(sys.prefix) / ".installed"
    if not stamp.is_file():
        pytest.skip(f"not run from the project's virtual environment ({stamp} is missing)")
    old = stamp.stat().st_mtime - 3600
    os.utime(clone / "pyproject.toml", (old, old))
    return clone


def make_review(clone: Path, experiments: Path) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "MAKEFLAGS", "MFLAGS")}
    return subprocess.run(["make", "--no-print-directory", "review", "BASE=HEAD", f"VENV={sys.prefix}",
                           f"EXPERIMENTS={experiments}"], cwd=clone, env=env, capture_output=True, text=True,
                          timeout=900)


def test_make_review_of_head_on_a_clean_tree(clean_clone, tmp_path):
    small = tmp_path / "review_small.toml"
    small.write_text(SMALL_TOML)
    first = make_review(clean_clone, small)
    assert first.returncode == 0, first.stdout[-3000:] + first.stderr[-3000:]
    sha = subprocess.run(["git", "rev-parse", "HEAD"], cwd=clean_clone, capture_output=True, text=True).stdout.strip()
    base = clean_clone / "build" / "review" / sha
    assert (base / ".git").is_file() and (base / "build" / "fmus" / "CartPole.fmu").is_file()
    summaries = [tuple(map(int, m)) for m in SUMMARY.findall(first.stderr)]
    assert summaries == [(4, 0, 4, 0), (4, 0, 4, 0)], first.stderr     # base, then the working tree

    data = json.loads((clean_clone / "build" / "review" / "compare.json").read_text())
    assert data["regressions"] == [] and data["improvements"] == [] and data["changed"] == []
    assert data["base"]["path"] == str(base / "build" / "results")
    assert data["base"]["git_commits"] == data["candidate"]["git_commits"] == [sha]
    assert data["base"]["git_dirty"] is False and data["candidate"]["git_dirty"] is False
    # each side ran its own code: the base's runs recorded the base's FMU, the candidate's its own
    base_manifest = json.loads((base / "build" / "results" / "review_small" / "manifest.json").read_text())
    assert base_manifest["provenance"]["fmu"]["path"] == str(base / "build" / "fmus" / "CartPole.fmu")
    assert (clean_clone / "build" / "review" / "compare.html").stat().st_size > 1_000_000

    second = make_review(clean_clone, small)
    assert second.returncode == 0, second.stdout[-3000:] + second.stderr[-3000:]
    summaries = [tuple(map(int, m)) for m in SUMMARY.findall(second.stderr)]
    assert summaries == [(4, 4, 0, 0), (4, 4, 0, 0)], second.stderr    # both sides from their caches


def test_make_review_without_a_valid_base_is_a_usage_error(clean_clone, tmp_path):
    small = tmp_path / "review_small.toml"
    small.write_text(SMALL_TOML)
    env = {k: v for k, v in os.environ.items() if k not in ("MAKEFLAGS", "MFLAGS")}
    missing = subprocess.run(["make", "--no-print-directory", "review", f"VENV={sys.prefix}"], cwd=clean_clone,
                             env=env, capture_output=True, text=True, timeout=300)
    assert missing.returncode != 0 and "make review BASE=main" in missing.stderr
    wrong = subprocess.run(["make", "--no-print-directory", "review", "BASE=no-such-revision", f"VENV={sys.prefix}"],
                           cwd=clean_clone, env=env, capture_output=True, text=True, timeout=300)
    assert wrong.returncode != 0 and "BASE=no-such-revision is not a commit" in wrong.stderr
    assert not (clean_clone / "build" / "review").exists()
