"""Command line: ``python -m reports build [RESULTS_DIR...] [--out DIR]`` and
``python -m reports compare BASE CANDIDATE [--out DIR] [--tolerance FRACTION]``."""

from __future__ import annotations

import argparse
import sys

from reports.build import build_reports
from reports.compare import DEFAULT_TOLERANCE, ComparisonError, compare
from reports.compare_page import remove_outputs, write_comparison

#: Exit code when every report was written but some runs or experiment folders were damaged.
EXIT_DAMAGED = 1
#: Exit codes of ``compare``: nothing regressed, something did, the sides cannot be compared.
EXIT_SAME_OR_BETTER, EXIT_REGRESSED, EXIT_USAGE = 0, 1, 2


def _tolerance(text: str) -> float:
    """``0.01`` or ``1%`` as the fraction 0.01."""
    try:
        value = float(text[:-1]) / 100 if text.strip().endswith("%") else float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r} (a fraction, 0.01, or a percentage, 1%)")
    if not 0.0 <= value < 1.0:
        raise argparse.ArgumentTypeError(f"{text!r} is outside [0, 1) (a fraction: 0.01 = 1 %)")
    return value


def run_compare(args: argparse.Namespace) -> int:
    """``python -m reports compare``: write the comparison, print the regressions, return the
    exit code."""
    try:
        comparison = compare(args.base, args.candidate, args.tolerance)
    except ComparisonError as exc:
        remove_outputs(args.out)
        for line in exc.lines:
            print(f"damaged: {line}", file=sys.stderr)
        print(f"python -m reports compare: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    html, data = write_comparison(comparison, args.out)
    size_kb = html.stat().st_size / 1024
    print(f"{html}  ({size_kb:.0f} KB)")
    print(data)
    for f in comparison.regressions:
        print(f"regressed: {f.experiment} / {f.scenario} / {f.controller}: {f.kind}, {f.requirement} "
              f"{_plain(f.before)} -> {_plain(f.after)}")
    print(f"{len(comparison.regressions)} regression(s), {len(comparison.improvements)} improvement(s), "
          f"{len(comparison.changed)} metric change(s) beyond the seeds' spread and "
          f"{args.tolerance:.3g} relative; {len(comparison.timing)} wall-clock change(s) not judged")
    return EXIT_REGRESSED if comparison.regressions else EXIT_SAME_OR_BETTER


def _plain(value) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    if isinstance(value, dict) and "float" in value:
        return str(value["float"])
    return str(value)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m reports", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    build = sub.add_parser("build", help="render one HTML report per experiment and an index")
    build.add_argument("results", nargs="*", default=["build/results"], metavar="RESULTS_DIR",
                       help="a results folder holding experiment folders, or experiment folders "
                            "(default: build/results)")
    build.add_argument("--out", default="build/reports", metavar="DIR",
                       help="where to write <experiment>.html and index.html (default: build/reports)")
    comp = sub.add_parser(
        "compare", help="compare two results folders: verdict flips, changed metrics, trajectories",
        description="Compare BASE and CANDIDATE (results folders, or two experiment folders): writes "
                    "DIR/compare.html and DIR/compare.json. Exit status: 0 nothing regressed, 1 something "
                    "did, 2 a side cannot be compared (not results, or damaged runs).")
    comp.add_argument("base", metavar="BASE", help="the results before the change (e.g. build/results of the base)")
    comp.add_argument("candidate", metavar="CANDIDATE", help="the results after the change")
    comp.add_argument("--out", default="build/compare", metavar="DIR",
                      help="where to write compare.html and compare.json (default: build/compare)")
    comp.add_argument("--tolerance", type=_tolerance, default=DEFAULT_TOLERANCE, metavar="FRACTION",
                      help="relative change below which a median is unchanged, besides the seeds' spread "
                           "(default 0.01 = 1 %%; also written as 1%%)")
    args = parser.parse_args(argv)
    if args.command == "compare":
        return run_compare(args)
    try:
        result = build_reports(args.results, args.out)
    except ValueError as exc:
        parser.exit(2, f"python -m reports build: error: {exc}\n")
    for path, seconds in zip(result.reports, result.seconds):
        size_kb = path.stat().st_size / 1024
        print(f"{path}  ({size_kb:.0f} KB, {seconds:.2f} s)")
    print(result.index)
    for line in result.damaged:
        print(f"damaged: {line}", file=sys.stderr)
    return EXIT_DAMAGED if result.damaged else 0


if __name__ == "__main__":
    sys.exit(main())
