"""Command line of the plant: ``python -m plants build --out build/fmus``.

``build`` writes ``CartPole.fmu`` (FMI 2.0, Model Exchange + Co-Simulation) and
``CartPole-fmi3.fmu`` (FMI 3.0); ``--plant DIR`` builds another plant folder (with its own
``model.toml``) instead. ``measure`` times one fmpy setReal + doStep(0.01) + getReal round trip
and writes ``fmu_roundtrip.json``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from plants.build import build_cartpole, build_fmu


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m plants", description=__doc__.splitlines()[0])
    commands = parser.add_subparsers(dest="command", required=True)
    build = commands.add_parser("build", help="build the plant FMUs (FMI 2.0 and FMI 3.0)")
    build.add_argument("--out", type=Path, default=Path("build/fmus"), help="output folder (default build/fmus)")
    build.add_argument("--plant", type=Path, default=None,
                       help="plant folder with model.toml (default: the cart-pole)")
    measure = commands.add_parser("measure", help="time one fmpy setReal + doStep + getReal round trip")
    measure.add_argument("--fmu", type=Path, default=Path("build/fmus/CartPole.fmu"), help="FMI 2 FMU to drive")
    measure.add_argument("--out", type=Path, default=Path("build/bench"), help="output folder (default build/bench)")
    args = parser.parse_args(argv)

    if args.command == "measure":
        from plants.measure import main as measure_main

        if not args.fmu.is_file():
            print(f"error: {args.fmu} does not exist; run `python -m plants build` first", file=sys.stderr)
            return 1
        result = measure_main(args.fmu, args.out)
        print(f"{result['median_us']:.1f} us median per round trip "
              f"(set {result['set_us']:.1f}, doStep {result['step_us']:.1f}, get {result['get_us']:.1f}); "
              f"written to {args.out / 'fmu_roundtrip.json'}")

    if args.command == "build":
        try:
            if args.plant is None:
                paths = build_cartpole(args.out)
            else:
                paths = (build_fmu(args.plant, args.out, 2), build_fmu(args.plant, args.out, 3))
        except (ValueError, RuntimeError, FileNotFoundError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 1
        for path in paths:
            print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
