"""Per-step wall time of linear MPC solvers on the steps that matter: those with active bounds.

States: the closed loops of the shipped experiments, recorded as the controller saw them —
``experiments/large_tilt.toml`` (3 seeds, first 150 steps: N = 40, |F| ≤ 15 N, track ±0.3 m
and angle ±0.5 rad soft) and ``experiments/monte_carlo.toml`` (16 random plants × 3 seeds,
N = 20, |F| ≤ 20 N, track ±1 m soft; the steps of each run up to its last constrained one),
each run on the FMU with the experiment's noise, with the ``mpc-active-set`` controller in
the loop (its moves are the reference's to ~1e-8 N). Each recorded step is solved once by the
reference — Clarabel at 1e-12 on the scaled sparse QP (:class:`designs.mpc.ClarabelReference`)
— and is *hard* when any inequality (force bound, soft track or angle bound) is active at that
optimum.

Every method steps through every recorded run in order from a fresh start (so it warm starts
from its own previous step, as in a loop, and the first step of a run is cold); the runs are
repeated ``ROUNDS`` times, the methods interleaved within each round, and the per-step minimum
wall time is kept (the machine is shared). The time is that of the whole step as a user calls
it (bounds written, solver called, move read).

Output ``<out_dir>/mpc_hard.json``: one record per method with ``method``, ``steps``,
``hard_steps``, ``median_us``, ``p95_us``, ``p99_us``, ``max_us`` (all steps),
``hard_median_us``, ``hard_p95_us``, ``hard_p99_us``, ``hard_max_us`` (hard steps only),
``max_dev_N`` (largest |u − u_reference| over all steps), ``iterations_median`` (median
solver iterations over the hard steps) and ``retries`` (steps solved by a retry solver).
``mpc_hard_meta.json`` holds the problem, the machine's load and per-method notes.
"""

from __future__ import annotations

import json
import os
import platform
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from designs.mpc import QP_INFTY, ClarabelReference, ClarabelRetry, MPCDesign, build_qp
from designs.mpc_active_set import ActiveSetMPC, condense
from designs.mpc_osqp import OsqpMPC
from designs.native import quiet_c_output

ROUNDS = 3
#: experiments whose states the NMPC is timed on too (its targets are stated for large_tilt)
NMPC_EXPERIMENTS = ("large_tilt",)
EXPERIMENTS = (("experiments/large_tilt.toml", 150), ("experiments/monte_carlo.toml", 100))
#: the kind whose closed loop is recorded, and the kinds whose design the bench uses
RECORD_KIND = "mpc-active-set"
FIELDS = ("method", "steps", "hard_steps", "median_us", "p95_us", "p99_us", "max_us", "hard_median_us",
          "hard_p95_us", "hard_p99_us", "hard_max_us", "max_dev_N", "iterations_median", "retries")


@dataclass
class Segment:
    """One recorded run: its design, the states (steps, n_x) the controller saw, the reference
    moves [N] and which steps are hard."""

    name: str
    design: MPCDesign
    X: np.ndarray
    u_ref: np.ndarray
    hard: np.ndarray
    nmpc: tuple | None = None     # (CasADi twin, horizon) of the experiment's nmpc-casadi, if timed


class _Recorder:
    """A controller that records (t, y) of every step and passes everything through."""

    def __init__(self, ctrl, limit: int) -> None:
        self.ctrl, self.limit, self.ys = ctrl, limit, []

    def reset(self) -> None:
        self.ys = []
        self.ctrl.reset()

    def observe_applied(self, t, u) -> None:
        self.ctrl.observe_applied(t, u)

    def step(self, t, y):
        if len(self.ys) < self.limit:
            self.ys.append(np.array(y, dtype=float))
        return self.ctrl.step(t, y)


def record_segments(root: Path = Path(".")) -> list[Segment]:
    """Run the MPC of each experiment file on its FMU and record the states (module docstring)."""
    from experiments import execute
    from experiments.config import expand_runs, load_experiment

    segments: list[Segment] = []
    for path, limit in EXPERIMENTS:
        config = load_experiment(root / path)
        refs: dict = {}
        for index, run in enumerate(expand_runs(config)):
            ctl = run["controller"]
            if ctl["kind"] != RECORD_KIND:
                continue
            fmu = str(root / run["plant"]["fmu"]) if not os.path.isabs(run["plant"]["fmu"]) else run["plant"]["fmu"]
            loop = execute.build_closed_loop(run, fmu)
            ctx = loop.context
            rec = _Recorder(loop.built.controller, limit)
            loop.simulate(rec)
            design = loop.built.controller.design   # the MPC the run used
            key = design.horizon, design.model.A.tobytes(), design.u_max, design.soft_bound.tobytes()
            ref = refs.setdefault(key, ClarabelReference(design))
            X = np.array(rec.ys)
            u_ref, hard = np.zeros(len(X)), np.zeros(len(X), bool)
            for k, x in enumerate(X):
                u_ref[k], _, z = ref.solve(x)
                hard[k] = ref.is_hard(z, x)
            if config.name == "monte_carlo":
                if not hard.any():
                    continue
                last = int(np.flatnonzero(hard)[-1]) + 1
                X, u_ref, hard = X[:last + 1], u_ref[:last + 1], hard[:last + 1]
            name = f"{config.name}/run{index}/seed{run['seed']}"
            nmpc = None
            if config.name in NMPC_EXPERIMENTS and ctx.nonlinear is not None:
                horizons = [c.params["horizon"] for c in config.controllers if c.kind == "nmpc-casadi"]
                nmpc = (ctx.nonlinear, int(horizons[0])) if horizons else None
            segments.append(Segment(name, design, X, u_ref, hard, nmpc))
    execute.close_plants()
    return segments


# --------------------------------------------------------------------------- methods
# Each: build(design) -> object with reset() and move(x) -> (u [N], iterations, retried).

class OursActiveSet:
    name = "mpc-active-set"

    def __init__(self, design: MPCDesign) -> None:
        self.c = ActiveSetMPC(design)

    def reset(self) -> None:
        self.c.reset()

    def move(self, x):
        s = self.c.step(0.0, x)
        return float(s.u[0]), s.extras["iterations"], s.extras["solver"] != "active-set"


class OursOsqp:
    name = "mpc-osqp"

    def __init__(self, design: MPCDesign) -> None:
        self.c = OsqpMPC(design)

    def reset(self) -> None:
        self.c.reset()

    def move(self, x):
        s = self.c.step(0.0, x)
        return float(s.u[0]), s.extras["iterations"], s.extras["solver"] not in ("osqp", "osqp+polish")


class _CondensedSlacks:
    """The condensed QP with its slacks as variables, v = (ũ, σ): ½vᵀHv + fᵀv, simple bounds
    lb ≤ ũ ≤ ub, σ ≥ 0, rows c_iᵀũ − e_i σ_s(i) ≤ h_i (upper and lower soft row of one state and
    stage share σ) — what a general dense QP solver is given."""

    def __init__(self, design: MPCDesign) -> None:
        if design.du_max is not None:
            raise ValueError("the bench's dense peers take no rate bound")
        cq = self.cq = condense(design)
        N = cq.n
        ib = cq.blocks
        rows = [r for name in ("soft_upper", "soft_lower") if name in ib for r in range(ib[name].start, ib[name].stop)]
        n_s = (ib["soft_upper"].stop - ib["soft_upper"].start) if "soft_upper" in ib else 0
        self.n, self.N, self.n_s = N + n_s, N, n_s
        self.H = np.zeros((self.n, self.n))
        self.H[:N, :N] = cq.H
        self.H[N:, N:] = 2.0 * cq.rho2 * np.eye(n_s)
        self.f_sig = np.full(n_s, cq.rho1)
        self.A = np.zeros((len(rows), self.n))
        for r_, i in enumerate(rows):
            self.A[r_, :N] = cq.C[i]
            s_idx = (i - ib["soft_upper"].start) % n_s if n_s else 0
            self.A[r_, N + s_idx] = -cq.e[i]
        self.rows = np.array(rows, dtype=int)
        up = cq.Hp[ib["input_upper"]][:, -1]
        lo = -cq.Hp[ib["input_lower"]][:, -1]
        self.lbx = np.concatenate([lo, np.zeros(n_s)])
        self.ubx = np.concatenate([up, np.full(n_s, 1e30)])
        self.Hp_rows = cq.Hp[self.rows]
        # shift of the variables and rows one stage on (warm starts)
        n_x_soft = n_s // N if N else 0
        self.shift_v = np.concatenate([np.minimum(np.arange(N) + 1, N - 1),
                                       N + np.minimum(np.arange(n_s) + n_x_soft, n_s - 1)])
        self.shift_r = np.array([cq.shift[i] for i in rows])
        pos = {i: r_ for r_, i in enumerate(rows)}
        self.shift_r = np.array([pos.get(int(s), r_) if s >= 0 else r_ for r_, s in enumerate(self.shift_r)])

    def data(self, x):
        """(f, b_upper of the rows) at absolute state x (no reference, no rate bound)."""
        d = self.cq
        p = d.parameter((np.asarray(x) - self.design_x_op) * self.inv_xs, 0.0, 0.0)
        f = np.concatenate([d.Fp @ p, self.f_sig])
        return f, self.Hp_rows @ p

    def bind(self, design: MPCDesign) -> "_CondensedSlacks":
        self.design_x_op = np.asarray(design.model.x_op, float)
        self.inv_xs = 1.0 / design.x_scale
        self.u_op, self.u_scale = float(design.model.u_op[0]), float(design.u_scale[0])
        return self


class DaqpWarm:
    """DAQP (dual active set, dense) on the condensed QP with slacks, called as its Python API
    is meant to be: ``daqp.solve`` per step, warm started by ``sense`` from the previous
    working set shifted by one stage (the API sets up and factorizes H on every call)."""

    name = "daqp-warm"

    def __init__(self, design: MPCDesign) -> None:
        import daqp

        self.daqp = daqp
        self.q = _CondensedSlacks(design).bind(design)
        q = self.q
        self.H = np.ascontiguousarray(q.H)
        self.A = np.ascontiguousarray(q.A)
        self.blower = np.concatenate([q.lbx, np.full(len(q.rows), -1e30)])
        self.n_b = q.n
        self.shift = np.concatenate([q.shift_v, q.n + q.shift_r]).astype(int)
        self.reset()

    def reset(self) -> None:
        self.sense = np.zeros(self.n_b + len(self.q.rows), dtype=np.int32)

    def move(self, x):
        f, bu_rows = self.q.data(x)
        bupper = np.concatenate([self.q.ubx, bu_rows])
        sense = self.sense[self.shift].copy()
        xs, _, flag, info = self.daqp.solve(self.H, f, self.A, bupper, self.blower, sense,
                                            primal_tol=1e-9, iter_limit=2000)
        lam = np.asarray(info["lam"])
        self.sense = np.where(np.abs(lam) > 0, 1, 0).astype(np.int32)
        if flag != 1:
            self.reset()
            return float("nan"), int(info["iterations"]), False
        return self.q.u_op + float(xs[0]) * self.q.u_scale, int(info["iterations"]), False


class ClarabelSparse:
    """Clarabel (interior point, default tolerances) on the scaled sparse QP, set up once and
    updated (:class:`designs.mpc.ClarabelRetry`, what mpc-osqp's retry uses)."""

    name = "clarabel"

    def __init__(self, design: MPCDesign) -> None:
        self.d = design
        self.qp = build_qp(design)
        self.solver = ClarabelRetry(self.qp.P, self.qp.A)
        self.l = np.clip(self.qp.l, -QP_INFTY, QP_INFTY)
        self.u = np.clip(self.qp.u, -QP_INFTY, QP_INFTY)
        self.rows = self.qp.layout.row_initial()
        self.iu = self.qp.layout.u(0)

    def reset(self) -> None:
        pass

    def move(self, x):
        xt = (np.asarray(x) - self.d.model.x_op) / self.d.x_scale
        self.l[self.rows] = xt
        self.u[self.rows] = xt
        ok, _, it, z, _ = self.solver.solve(self.qp.q0, self.l, self.u)
        if not ok:
            return float("nan"), it, False
        return float(self.d.model.u_op[0] + z[self.iu][0] * self.d.u_scale[0]), it, False


class PiqpSparse:
    """PIQP (proximal interior point, sparse) on the scaled sparse QP: dynamics as equalities,
    the other rows as two-sided inequalities, set up once, b updated per step."""

    name = "piqp"

    def __init__(self, design: MPCDesign) -> None:
        import piqp

        self.d = design
        qp = self.qp = build_qp(design)
        L = qp.layout
        eq = np.asarray(qp.l == qp.u)
        A = qp.A.tocsr()
        self.eq_rows = np.flatnonzero(eq)
        self.b = qp.l[eq].copy()
        self.n_x = design.n_x
        self.s = piqp.SparseSolver()
        self.s.settings.verbose = False
        self.s.settings.eps_abs = 1e-9
        self.s.settings.eps_rel = 1e-9
        self.s.setup(sp.triu(qp.P, format="csc"), qp.q0, A[eq].tocsc(), self.b,
                     A[~eq].tocsc(), np.clip(qp.l[~eq], -1e30, 1e30), np.clip(qp.u[~eq], -1e30, 1e30))
        self.iu = L.u(0)

    def reset(self) -> None:
        pass

    def move(self, x):
        self.b[: self.n_x] = (np.asarray(x) - self.d.model.x_op) / self.d.x_scale
        self.s.update(b=self.b)
        status = self.s.solve()
        r = self.s.result
        if str(status).split(".")[-1] != "PIQP_SOLVED":
            return float("nan"), int(r.info.iter), False
        return float(self.d.model.u_op[0] + r.x[self.iu][0] * self.d.u_scale[0]), int(r.info.iter), False


class OsqpTextbook:
    """OSQP's MPC example on this problem (physical units, OSQP defaults, eps 1e-5)."""

    name = "osqp-textbook"

    def __init__(self, design: MPCDesign) -> None:
        from benchmarks.mpc import TextbookOsqpMPC

        self.design = design
        self.c = TextbookOsqpMPC(design)

    def reset(self) -> None:
        self.__init__(self.design)

    def move(self, x):
        u = self.c.move(np.asarray(x) - self.design.model.x_op)
        info = self.c.prob._solver.info if hasattr(self.c.prob, "_solver") else None
        return u, int(info.iter) if info is not None else -1, False


class CasadiConic:
    """A dense QP solver through CasADi's ``conic`` on the condensed QP with slacks, warm
    started from the previous primal and dual solution (as CasADi passes them on)."""

    plugin = ""
    options: dict = {}

    def __init__(self, design: MPCDesign) -> None:
        import casadi as ca

        self.q = _CondensedSlacks(design).bind(design)
        q = self.q
        with quiet_c_output():
            self.solver = ca.conic(f"bench_{self.plugin}", self.plugin,
                                   {"h": ca.DM(q.H).sparsity(), "a": ca.DM(q.A).sparsity()}, dict(self.options))
        self.H, self.A = ca.DM(q.H), ca.DM(q.A)
        self.lba = np.full(len(q.rows), -np.inf)
        self.lbx, self.ubx = q.lbx, np.where(q.ubx >= 1e30, np.inf, q.ubx)
        self.reset()

    def reset(self) -> None:
        self.x0 = np.zeros(self.q.n)
        self.lam_x0 = np.zeros(self.q.n)
        self.lam_a0 = np.zeros(len(self.q.rows))

    def move(self, x):
        f, bu = self.q.data(x)
        with quiet_c_output():     # qpOASES prints its licence and warnings on stdout
            sol = self.solver(h=self.H, g=f, a=self.A, lba=self.lba, uba=bu, lbx=self.lbx, ubx=self.ubx,
                              x0=self.x0, lam_x0=self.lam_x0, lam_a0=self.lam_a0)
        st = self.solver.stats()
        it = int(st.get("iter_count", -1))
        if not st.get("success", False):
            self.reset()
            return float("nan"), it, False
        v = np.asarray(sol["x"]).reshape(-1)
        self.x0 = v[self.q.shift_v]
        self.lam_x0 = np.asarray(sol["lam_x"]).reshape(-1)[self.q.shift_v]
        self.lam_a0 = np.asarray(sol["lam_a"]).reshape(-1)[self.q.shift_r]
        return self.q.u_op + float(v[0]) * self.q.u_scale, it, False


class QpoasesCasadi(CasadiConic):
    name = "qpoases-casadi"
    plugin = "qpoases"
    options = {"printLevel": "none", "error_on_fail": False}


class HpipmCasadi:
    """HPIPM (Riccati-based interior point) through CasADi's ``conic``, on the sparse QP in the
    stage-wise order it needs: w = [x̃_0, ũ_0, σ_1, x̃_1, ũ_1, σ_2, …, x̃_N], per stage the
    dynamics rows then the soft rows written on Ã x̃_k + B̃ ũ_k (= x̃_{k+1}), so that every row
    involves one stage; x̃_0 and the force bounds as variable bounds. Warm started from the
    previous primal and dual solution shifted by one stage."""

    name = "hpipm-casadi"

    def __init__(self, design: MPCDesign) -> None:
        import casadi as ca

        d = design
        if d.du_max is not None:
            raise ValueError("the bench's HPIPM peer takes no rate bound")
        N, n_x = d.horizon, d.n_x
        si = list(d.soft_index)
        n_s = len(si)
        Dx, Du = d.x_scale, float(d.u_scale[0])
        A_t = d.model.A * (1.0 / Dx)[:, None] * Dx[None, :]
        B_t = (d.model.B[:, 0] / Dx) * Du
        Q_t, S_t = d.Q * np.outer(Dx, Dx), d.S * np.outer(Dx, Dx)
        R_t = float(d.R[0, 0]) * Du**2
        blk = n_x + 1 + n_s
        n_w = N * blk + n_x
        per = n_x + 2 * n_s
        H = np.zeros((n_w, n_w))
        g = np.zeros(n_w)
        A = np.zeros((N * per, n_w))
        lba, uba = np.zeros(N * per), np.zeros(N * per)
        b_t = d.soft_bound / Dx[si]
        xop_t = d.model.x_op[si] / Dx[si]
        for k in range(N):
            ix, iu, isg = k * blk, k * blk + n_x, k * blk + n_x + 1
            H[ix:ix + n_x, ix:ix + n_x] = 2 * Q_t
            H[iu, iu] = 2 * R_t
            H[isg:isg + n_s, isg:isg + n_s] = 2 * d.slack_l2 * np.eye(n_s)
            g[isg:isg + n_s] = d.slack_l1
            r0 = k * per
            nxt = (k + 1) * blk
            A[r0:r0 + n_x, nxt:nxt + n_x] = np.eye(n_x)
            A[r0:r0 + n_x, ix:ix + n_x] = -A_t
            A[r0:r0 + n_x, iu] = -B_t
            for r_, j in enumerate(si):
                for side, sign in ((0, -1.0), (1, 1.0)):
                    row = r0 + n_x + 2 * r_ + side
                    A[row, ix:ix + n_x] = A_t[j]
                    A[row, iu] = B_t[j]
                    A[row, isg + r_] = sign * b_t[r_]
                    if side == 0:
                        lba[row], uba[row] = -np.inf, b_t[r_] - xop_t[r_]
                    else:
                        lba[row], uba[row] = -b_t[r_] - xop_t[r_], np.inf
        H[N * blk:, N * blk:] = 2 * S_t
        self.lbx, self.ubx = np.full(n_w, -np.inf), np.full(n_w, np.inf)
        u_op = float(d.model.u_op[0])
        for k in range(N):
            self.lbx[k * blk + n_x] = (d.u_min - u_op) / Du
            self.ubx[k * blk + n_x] = (d.u_max - u_op) / Du
            self.lbx[k * blk + n_x + 1:(k + 1) * blk] = 0.0
        self.H, self.A = ca.DM(sp.csc_matrix(H)), ca.DM(sp.csc_matrix(A))
        self.g, self.lba, self.uba = g, lba, uba
        self.solver = ca.conic("bench_hpipm", "hpipm", {"h": self.H.sparsity(), "a": self.A.sparsity()},
                               {"hpipm": {"warm_start": True, "mode": "robust", "iter_max": 200},
                                "error_on_fail": False})
        idx = np.arange(n_w)
        self.shift_w = idx.copy()           # stage k ← stage k + 1; the last stage and x_N repeated
        self.shift_w[:(N - 1) * blk] += blk
        rows = np.arange(N * per)
        self.shift_a = np.concatenate([rows[per:], rows[(N - 1) * per:]])
        self.d, self.n_w, self.n_x, self.iu, self.Du = d, n_w, n_x, n_x, Du
        self.inv_xs = 1.0 / Dx
        self.reset()

    def reset(self) -> None:
        self.x0 = np.zeros(self.n_w)
        self.lam_x0 = np.zeros(self.n_w)
        self.lam_a0 = np.zeros(self.A.shape[0])

    def move(self, x):
        xt = (np.asarray(x) - self.d.model.x_op) * self.inv_xs
        self.lbx[: self.n_x] = xt
        self.ubx[: self.n_x] = xt
        x0 = self.x0.copy()
        x0[: self.n_x] = xt
        with quiet_c_output():
            sol = self.solver(h=self.H, g=self.g, a=self.A, lba=self.lba, uba=self.uba, lbx=self.lbx,
                              ubx=self.ubx, x0=x0, lam_x0=self.lam_x0, lam_a0=self.lam_a0)
        st = self.solver.stats()
        it = int(st.get("iter_count", -1))
        w = np.asarray(sol["x"]).reshape(-1)
        if not st.get("success", False) and not np.all(np.isfinite(w)):
            self.reset()
            return float("nan"), it, False
        self.x0 = w[self.shift_w]
        self.lam_x0 = np.asarray(sol["lam_x"]).reshape(-1)[self.shift_w]
        self.lam_a0 = np.asarray(sol["lam_a"]).reshape(-1)[self.shift_a]
        return float(self.d.model.u_op[0] + w[self.iu] * self.Du), it, False


class Nmpc:
    """nmpc-casadi as the experiment configures it (its horizon, the default solver), on the
    same MPCDesign as the linear MPCs; timed on the states of :data:`NMPC_EXPERIMENTS` only.
    Its ``max_dev_N`` against the linear reference is the model difference, not an error."""

    name = "nmpc-casadi"
    needs_nmpc = True
    solver: str | None = None          # the default (designs.nmpc_casadi.DEFAULT_SOLVER)

    def __init__(self, design: MPCDesign, nmpc: tuple) -> None:
        from designs.mpc import mpc_design
        from designs.nmpc_casadi import NonlinearMPC

        model, horizon = nmpc
        d = mpc_design(design.model, horizon, design.Q, design.R, design.u_max,
                       bounds=_bounds(design), du_max=design.du_max, reference_state=design.reference_state)
        self.c = NonlinearMPC.from_design(model, d, solver=self.solver)

    def reset(self) -> None:
        self.c.reset()

    def move(self, x):
        s = self.c.step(0.0, x)
        return float(s.u[0]), s.extras["iterations"], s.extras["solver"] != self.c.solver_name


class NmpcHpipm(Nmpc):
    """nmpc-casadi with CasADi's SQP and HPIPM (multiple shooting), the default before the
    condensed SQP of designs/nmpc_sqp.py; the same NLP, for the ratio."""

    name = "nmpc-casadi (sqp-hpipm)"
    solver = "sqp-hpipm"


def _bounds(design: MPCDesign) -> tuple:
    """The bounds of a design's constraints, as :func:`designs.mpc.mpc_design` takes them."""
    from plants.problem import Bound

    return tuple(Bound(c.variable, c.op + c.lower if np.isfinite(c.lower) else None,
                       c.op + c.upper if np.isfinite(c.upper) else None, soft=c.soft, name=c.name)
                 for c in design.constraints)


METHODS = (OursActiveSet, OursOsqp, DaqpWarm, PiqpSparse, ClarabelSparse, OsqpTextbook, QpoasesCasadi,
           HpipmCasadi, Nmpc, NmpcHpipm)

#: what is not in the bench, and why
NOT_RUN = {
    "tinympc": "not installed with the project: tinympc 0.0.8 pins scipy < 1.12, and resolving that "
               "downgrades numpy below what cvxpy needs. TinyMPC (ADMM on the Riccati structure) also "
               "has only hard box bounds on states and inputs: the soft track and angle bounds with "
               "their L1 + L2 penalty cannot be stated, so it would solve a different problem "
               "(infeasible where the cart starts outside the track).",
}


# --------------------------------------------------------------------------- timing

def _time_method(make, segments: list[Segment], cache: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """One pass of a method over all segments: per-step time [s], move [N], iterations, retries."""
    times, moves, iters, retries = [], [], [], 0
    for seg in _segments_of(make, segments):
        key = (make.name, id(seg.design))
        if key not in cache:
            cache[key] = make(seg.design, seg.nmpc) if getattr(make, "needs_nmpc", False) else make(seg.design)
        m = cache[key]
        m.reset()
        for x in seg.X:
            t0 = time.perf_counter()
            u, it, retried = m.move(x)
            times.append(time.perf_counter() - t0)
            moves.append(u)
            iters.append(it)
            retries += int(retried)
    return np.array(times), np.array(moves), np.array(iters), retries


def _segments_of(make, segments: list[Segment]) -> list[Segment]:
    return [s for s in segments if s.nmpc is not None] if getattr(make, "needs_nmpc", False) else segments


def run(segments: list[Segment], rounds: int = ROUNDS, methods=METHODS) -> tuple[list[dict], dict]:
    best: dict = {}
    info: dict = {}
    errors: dict = {}
    cache: dict = {}
    for _ in range(rounds):
        for make in methods:
            if make.name in errors:
                continue
            try:
                t, u, it, retries = _time_method(make, segments, cache)
            except Exception as exc:   # noqa: BLE001 -- a peer that cannot run is reported, not fatal
                errors[make.name] = f"{type(exc).__name__}: {exc}"
                continue
            best[make.name] = t if make.name not in best else np.minimum(best[make.name], t)
            info[make.name] = (u, it, retries)
    records = []
    for make in methods:
        if make.name not in best:
            continue
        t, (u, it, retries) = best[make.name] * 1e6, info[make.name]
        segs = _segments_of(make, segments)
        u_ref = np.concatenate([s.u_ref for s in segs])
        hard = np.concatenate([s.hard for s in segs])
        dev = np.abs(u - u_ref)
        th = t[hard]
        rec = dict(method=make.name, steps=int(t.size), hard_steps=int(hard.sum()),
                   median_us=float(np.median(t)), p95_us=float(np.percentile(t, 95)),
                   p99_us=float(np.percentile(t, 99)), max_us=float(t.max()),
                   hard_median_us=float(np.median(th)), hard_p95_us=float(np.percentile(th, 95)),
                   hard_p99_us=float(np.percentile(th, 99)), hard_max_us=float(th.max()),
                   max_dev_N=float(np.nanmax(dev)) if np.all(np.isfinite(u)) else float("inf"),
                   iterations_median=float(np.median(it[hard])), retries=int(retries))
        assert tuple(rec) == FIELDS
        records.append(rec)
    return records, errors


def _ratios(records: list[dict], slow: str, fast: str) -> dict:
    """Time of method ``slow`` over method ``fast``, per statistic, measured in the same run."""
    by = {r["method"]: r for r in records}
    if slow not in by or fast not in by:
        return {}
    return {k: by[slow][k] / by[fast][k] for k in ("median_us", "p95_us", "p99_us", "max_us",
                                                    "hard_median_us", "hard_p95_us", "hard_max_us")
            if by[fast][k] > 0}


def main(out_dir: str | os.PathLike = "build/bench") -> list[dict]:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    segments = record_segments()
    t_rec = time.perf_counter() - t0
    load_before = os.getloadavg()
    records, errors = run(segments)
    load_after = os.getloadavg()
    (out / "mpc_hard.json").write_text(json.dumps(records, indent=2) + "\n")
    meta = {
        "segments": [{"name": s.name, "horizon": s.design.horizon, "steps": int(len(s.X)),
                      "hard_steps": int(s.hard.sum())} for s in segments],
        "rounds": ROUNDS, "reference": "Clarabel on the scaled sparse QP, gap and feasibility tolerances 1e-12",
        "hard_step": "any inequality active at the reference optimum (force bound, soft track or angle bound)",
        "iterations_median": "median over the hard steps",
        "nmpc-casadi": "timed on the large_tilt states only (N = 25 as configured there); its max_dev_N is "
                       "against the linear MPC's reference, i.e. the model difference",
        "nmpc-casadi (sqp-hpipm)": "the same NLP with CasADi's SQP and HPIPM, the default before "
                                   "designs/nmpc_sqp.py; nmpc_hpipm_over_default holds the time ratios",
        "nmpc_hpipm_over_default": _ratios(records, "nmpc-casadi (sqp-hpipm)", "nmpc-casadi"),
        "failed_to_run": errors, "not_run": NOT_RUN,
        "loadavg_before": load_before, "loadavg_after": load_after, "recording_s": t_rec,
        "machine": platform.platform(), "cpu_count": os.cpu_count(),
    }
    (out / "mpc_hard_meta.json").write_text(json.dumps(meta, indent=2) + "\n")
    _print(records, errors)
    return records


def _print(records: list[dict], errors: dict) -> None:
    head = f"{'method':16s} {'steps':>5s} {'hard':>4s} {'med':>7s} {'p99':>7s} {'max':>7s} " \
           f"{'h.med':>7s} {'h.p95':>7s} {'h.p99':>7s} {'h.max':>7s} {'dev [N]':>9s} {'it':>5s} {'retry':>5s}"
    print("hard-step MPC bench, µs per step (min over rounds)")
    print(head)
    for r in records:
        print(f"{r['method']:16s} {r['steps']:5d} {r['hard_steps']:4d} {r['median_us']:7.0f} {r['p99_us']:7.0f} "
              f"{r['max_us']:7.0f} {r['hard_median_us']:7.0f} {r['hard_p95_us']:7.0f} {r['hard_p99_us']:7.0f} "
              f"{r['hard_max_us']:7.0f} {r['max_dev_N']:9.1e} {r['iterations_median']:5.0f} {r['retries']:5d}")
    for k, v in errors.items():
        print(f"{k}: could not run: {v}")
