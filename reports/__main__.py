"""Command line: ``python -m reports build [RESULTS_DIR...] [--out DIR]``."""

from __future__ import annotations

import argparse
import sys

from reports.build import build_reports

#: Exit code when every report was written but some runs or experiment folders were damaged.
EXIT_DAMAGED = 1


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m reports", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    build = sub.add_parser("build", help="render one HTML report per experiment and an index")
    build.add_argument("results", nargs="*", default=["build/results"], metavar="RESULTS_DIR",
                       help="a results folder holding experiment folders, or experiment folders "
                            "(default: build/results)")
    build.add_argument("--out", default="build/reports", metavar="DIR",
                       help="where to write <experiment>.html and index.html (default: build/reports)")
    args = parser.parse_args(argv)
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
