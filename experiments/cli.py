"""Command line: ``python -m experiments run|validate|verify|list|export``."""

from __future__ import annotations

import argparse
import socket
import sys
from pathlib import Path
from urllib.parse import urlsplit

from experiments.config import ConfigError, load_experiment

#: Seconds the command line waits for the scheduler's TCP port before giving up.
CONNECT_TIMEOUT_S = 5.0
#: Exit code of a batch ended by Ctrl-C (128 + SIGINT, as a shell reports it).
EXIT_INTERRUPTED = 130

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
    run.add_argument("--rerun-failed", action="store_true",
                     help="run every failed run again (environmental failures always are)")
    run.add_argument("--worker-timeout", type=float, default=60.0, metavar="SECONDS",
                     help="with --scheduler: stop when no worker has been connected for this long "
                          "(default 60), keeping the finished results")
    val = sub.add_parser("validate", help="check experiment files without running anything")
    val.add_argument("files", nargs="+")
    ver = sub.add_parser("verify", help="check a results folder (or one experiment folder of it) against its "
                                        "seals (sizes and sha256 of every file); exit 1 if something is "
                                        "damaged, 2 if the folder holds no results")
    ver.add_argument("out", nargs="?", default="build/results",
                     help="results folder or experiment folder (default build/results)")
    exp = sub.add_parser("export", help="export the designed controllers as FMUs and the closed loops as SSP")
    exp.add_argument("files", nargs="+", help="experiment TOML files")
    exp.add_argument("--out", default="build/export", help="export folder (default build/export)")
    lst = sub.add_parser("list", help="list the experiment files shipped in experiments/ (and large/)")
    lst.add_argument("folder", nargs="?", default=str(DEFAULT_DIR))
    return ap


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    try:
        return _command(args, argv)
    except KeyboardInterrupt:
        where = f"; finished runs are kept under {args.out}, run the same command again to complete " \
                "the batch" if args.command == "run" else ""
        print(f"interrupted{where}", file=sys.stderr)
        return EXIT_INTERRUPTED


def _validate(files) -> int:
    from experiments.config import expand_runs
    from experiments.runner import duplicate_names

    bad = 0
    configs = []
    for f in files:
        try:
            cfg = load_experiment(f)
        except ConfigError as exc:
            print(f"invalid: {exc}", file=sys.stderr)
            bad += 1
        else:
            configs.append(cfg)
            print(f"ok: {f}: {cfg.name}: {len(expand_runs(cfg))} runs")
    problem = duplicate_names(configs)
    if problem:
        print(f"invalid: {problem}", file=sys.stderr)
        bad += 1
    return 1 if bad else 0


def _verify(out: str) -> int:
    import time

    from experiments.results import NoResults, verify

    t0 = time.perf_counter()
    try:
        check = verify(Path(out))
    except NoResults as exc:
        print(f"invalid: {exc}", file=sys.stderr)
        return 2
    for path, reason in check.damaged:
        print(f"damaged: {path}: {reason}", file=sys.stderr)
    print(f"{check.experiments} experiment(s), {check.runs} runs checked, {check.hashed / 2**20:.1f} MiB hashed, "
          f"{len(check.damaged)} damaged in {time.perf_counter() - t0:.2f} s")
    return 1 if check.damaged else 0


def _command(args, argv) -> int:
    if args.command == "validate":
        return _validate(args.files)
    if args.command == "verify":
        return _verify(args.out)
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
    if args.command == "export":
        return _export(args)
    return _run(args, argv)


def _export(args) -> int:
    from experiments.export import export_experiment
    from experiments.runner import load_all

    try:
        configs = load_all(args.files)
    except ConfigError as exc:
        print(f"invalid: {exc}", file=sys.stderr)
        return 2
    for cfg in configs:
        export_experiment(cfg, args.out, log=lambda s: print(s, file=sys.stderr))
        print(Path(args.out) / cfg.name / "export.json")
    return 0


def check_out(out: str) -> str | None:
    """A message when ``--out`` cannot be the results folder, else None."""
    path = Path(out)
    for parent in [path, *path.parents]:
        if parent.exists():
            if not parent.is_dir():
                what = "is" if parent == path else f"is inside {str(parent)!r}, which is"
                return (f"--out: {out!r} {what} a file, not a directory; "
                        "allowed: an existing directory or a new path")
            break
    return None


def check_scheduler(address: str, timeout: float = CONNECT_TIMEOUT_S) -> str | None:
    """Parse a Dask scheduler address and open its TCP port within ``timeout`` seconds;
    a message saying where it tried when that fails, else None."""
    allowed = "the address of a running Dask scheduler, tcp://host:port (e.g. tcp://127.0.0.1:8786)"
    text = address if "://" in address else f"tcp://{address}"
    try:
        parts = urlsplit(text)
        host, port = parts.hostname, parts.port
    except ValueError as exc:
        return f"--scheduler: {address!r} is not an address ({exc}); allowed: {allowed}"
    if parts.scheme != "tcp" or not host or port is None or parts.path not in ("", "/"):
        return f"--scheduler: {address!r} is not a tcp://host:port address; allowed: {allowed}"
    try:
        with socket.create_connection((host, port), timeout=timeout):
            pass
    except socket.timeout:
        return (f"--scheduler: no answer from {host}:{port} within {timeout:g} s "
                f"(tried {text}); allowed: {allowed}")
    except OSError as exc:
        return (f"--scheduler: cannot connect to {host}:{port} (tried {text}: "
                f"{exc.strerror or exc}); allowed: {allowed}")
    return None


def _run(args, argv) -> int:
    from experiments.lock import FolderLocked
    from experiments.runner import duplicate_names, load_all, run_batch

    def invalid(message: str) -> int:
        print(f"invalid: {message}", file=sys.stderr)
        return 2

    if args.jobs is not None and args.jobs < 1:
        return invalid(f"--jobs must be >= 1, got {args.jobs}")
    if not args.worker_timeout > 0:
        return invalid(f"--worker-timeout must be > 0 seconds, got {args.worker_timeout}")
    problem = check_out(args.out)
    if problem:
        return invalid(problem)
    try:
        configs = load_all(args.files)
    except ConfigError as exc:
        return invalid(str(exc))
    problem = duplicate_names(configs)
    if problem:
        return invalid(problem)
    if args.scheduler is not None:
        problem = check_scheduler(args.scheduler)
        if problem:
            return invalid(problem)
    command = " ".join(["python -m experiments", *(argv if argv is not None else sys.argv[1:])])
    try:
        report = run_batch(configs, args.out, jobs=args.jobs, scheduler=args.scheduler,
                           progress=not args.no_progress, command=command,
                           log=lambda s: print(s, file=sys.stderr), rerun_failed=args.rerun_failed,
                           worker_timeout=args.worker_timeout)
    except FolderLocked as exc:
        print(f"busy: {exc}", file=sys.stderr)
        return 3
    except OSError as exc:
        print(f"error: cannot write the results under {args.out}: {exc}", file=sys.stderr)
        return 1
    for d in report.out_dirs:
        print(d)
    if report.stopped:
        print(f"stopped: {report.stopped}", file=sys.stderr)
        return 1
    return 0
