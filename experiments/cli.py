"""Command line: ``python -m experiments run|validate|list|export``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from experiments.config import ConfigError, load_experiment

DEFAULT_DIR = Path(__file__).resolve().parent


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m experiments",
                                 description="Run declarative cart-pole experiments (TOML files).")
    sub = ap.add_subparsers(dest="command", required=True)
    run = sub.add_parser("run", help="run experiment files (cached, parallel) and write results")
    run.add_argument("files", nargs="+", help="experiment TOML files")
    run.add_argument("--jobs", "-j", type=int, default=None, help="local worker processes (default: all cores)")
    run.add_argument("--scheduler", default=None, metavar="ADDR",
                     help="Dask distributed scheduler address (e.g. tcp://host:8786); runs go there")
    run.add_argument("--out", default="build/results", help="results folder (default build/results)")
    run.add_argument("--no-progress", action="store_true", help="no progress bar")
    val = sub.add_parser("validate", help="check experiment files without running anything")
    val.add_argument("files", nargs="+")
    exp = sub.add_parser("export", help="export the designed controllers as FMUs and the closed loops as SSP")
    exp.add_argument("files", nargs="+", help="experiment TOML files")
    exp.add_argument("--out", default="build/export", help="export folder (default build/export)")
    lst = sub.add_parser("list", help="list the experiment files shipped in experiments/ (and large/)")
    lst.add_argument("folder", nargs="?", default=str(DEFAULT_DIR))
    return ap


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    if args.command == "validate":
        bad = 0
        for f in args.files:
            try:
                cfg = load_experiment(f)
            except ConfigError as exc:
                print(f"invalid: {exc}", file=sys.stderr)
                bad += 1
            else:
                from experiments.config import expand_runs

                print(f"ok: {f}: {cfg.name}: {len(expand_runs(cfg))} runs")
        return 1 if bad else 0
    if args.command == "list":
        from experiments.config import expand_runs

        folder = Path(args.folder)
        for f in sorted(folder.glob("*.toml")) + sorted((folder / "large").glob("*.toml")):
            try:
                cfg = load_experiment(f)
                print(f"{f}\t{cfg.name}\t{len(expand_runs(cfg))} runs\t{cfg.question}")
            except ConfigError as exc:
                print(f"{f}\tINVALID\t{exc}")
        return 0
    from experiments.runner import load_all, run_batch

    if args.command == "export":
        from experiments.export import export_experiment

        try:
            configs = load_all(args.files)
        except ConfigError as exc:
            print(f"invalid: {exc}", file=sys.stderr)
            return 2
        for cfg in configs:
            export_experiment(cfg, args.out, log=lambda s: print(s, file=sys.stderr))
            print(Path(args.out) / cfg.name / "export.json")
        return 0

    if args.jobs is not None and args.jobs < 1:
        print(f"invalid: --jobs must be >= 1, got {args.jobs}", file=sys.stderr)
        return 2

    try:
        configs = load_all(args.files)
    except ConfigError as exc:
        print(f"invalid: {exc}", file=sys.stderr)
        return 2
    command = " ".join(["python -m experiments", *(argv if argv is not None else sys.argv[1:])])
    report = run_batch(configs, args.out, jobs=args.jobs, scheduler=args.scheduler,
                       progress=not args.no_progress, command=command,
                       log=lambda s: print(s, file=sys.stderr))
    for d in report.out_dirs:
        print(d)
    return 0
