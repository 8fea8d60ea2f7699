"""``python -m benchmarks [OUT_DIR]``: the MPC benchmark, the hard-step MPC benchmark, the NMPC's
step time in the batch's worker processes, then the co-simulation and the exported-FMU ones if
present."""

from __future__ import annotations

import importlib.util
import sys


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    out_dir = args[0] if args else "build/bench"
    from benchmarks import mpc, mpc_hard, nmpc_batch

    mpc.main(out_dir)
    print()
    mpc_hard.main(out_dir)
    print()
    nmpc_batch.main(out_dir)
    if importlib.util.find_spec("benchmarks.cosim") is not None:
        from benchmarks import cosim

        print()
        cosim.main(out_dir)
    if importlib.util.find_spec("benchmarks.export") is not None:
        from benchmarks import export

        print()
        export.main(out_dir)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
