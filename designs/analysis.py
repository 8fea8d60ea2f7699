"""Closed-loop eigenvalues and stability margins of a loop broken at the plant input.

For u = −K x the loop transfer function at the plant input is

    L(s) = K (sI − A)⁻¹ B            (continuous design)
    L(z) = K (zI − Ad)⁻¹ Bd          (sampled loop: ZOH plant at the sample time, gain applied
                                     at the samples)

and the loop is stable for a gain k inserted at the input iff eig(A − k B K) is stable. Any
linear controller's loop has this form on a larger state (:mod:`designs.loops`: the
controller's own states, a filter, the computation delay of whole samples as z^{−d}).

Gain margin of an open-loop-unstable plant
    The stable gains form an interval [gm_low, gm_high] around 1 (gm_low > 0 because k = 0 is the
    unstable open loop). Its ends are the gains k = −1/L(jω) at the phase crossovers (L real and
    negative), including ω = π/dt for a sampled loop, where L is real. We find them on a dense
    frequency grid refined by root finding and report the crossover nearest to 1 on each side;
    tests confirm both ends with eigenvalues just inside and outside.
    python-control's ``stability_margins`` returns the same lower end for the cart-pole but, for the
    sampled loop, misses the Nyquist-frequency crossover that sets gm_high (control 0.10.2).

Phase margin: |180° + ∠L(jω)| (angle wrapped to (−180°, 180°]) at the gain crossover(s) |L| = 1,
the smallest phase change of either sign that makes L pass through −1; the smallest over the
crossovers is reported (python-control reports the signed value; they agree when it is positive).

Stability margin ``sm``: min_ω |1 + L(jω)| = 1/‖S‖∞; an LQR loop has ≥ 1, hence GM ⊇ [0.5, ∞),
PM ≥ 60°.

Disk margin ``disk_margin`` (balanced, skew σ = 0; Seiler, Packard & Gahinet 2020): the largest α
such that the loop stays stable for every input perturbation u → f u with f in the disk whose
real-axis diameter is [(1 − α/2)/(1 + α/2), (1 + α/2)/(1 − α/2)], i.e. for simultaneous gain
and phase changes: α = 1 / max_ω |S − ½| = min_ω 2|1 + L| / |1 − L|, with S = 1/(1 + L). It
guarantees the gains of that interval and a phase of ±2 atan(α/2); in the Nyquist plane L stays
outside the disk whose diameter is [−1/γ_low, −1/γ_high] (:func:`exclusion_disk`).

Delay margin ``delay_margin`` [s]: the smallest extra input delay δ for which L(e^{jωT}) e^{−jωδ}
passes through −1: δ = min over the gain crossovers ω_c of φ(ω_c)/ω_c, φ ∈ [0, 2π) the phase lag
that takes L(ω_c) to −1 (PM/ω_c at the crossover that sets it). For a sampled loop it is the
continuous delay margin of the discrete loop's frequency response: exact for δ a whole number
of samples (z^{−δ/T} = e^{−jωδ} on the unit circle), an approximation in between (a fractional
delay changes the ZOH response, not only its phase). A computation delay of d samples is part of
L (:func:`designs.loops.sampled_loop`), so ``delay_margin`` is what is left on top of it. For a
law that does not read the applied input (state feedback, LQI, PID) L is z^{−d} times the
undelayed loop: the crossovers stay, their phase drops by ω_c d T and the margin by d T exactly;
an LQG's filter is told the delayed input, so its loop changes otherwise (it lost 12 ms of its
33 ms for one 20 ms sample on noisy_partial). Infinite when |L| never crosses 1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import scipy.optimize

from designs.linear_model import LinearModel, discretize
from designs.validation import as_matrix


@dataclass(frozen=True)
class Margins:
    """Stability margins of the loop broken at the (single) plant input.

    Attributes
    ----------
    gm_low, gm_high : the loop stays stable for input gains k in (gm_low, gm_high); gm_high may be inf
    pm_deg : smallest phase margin [deg] (unsigned, see module doc) over the gain crossovers (nan if |L| never crosses 1)
    wgc : gain crossover frequency of ``pm_deg`` [rad/s]
    wpc_low, wpc_high : phase crossover frequencies setting gm_low / gm_high [rad/s] (nan if none)
    sm : stability margin min_ω |1 + L(jω)| (dimensionless)
    dt : 0 continuous, else the sample time [s]
    disk_margin : balanced disk margin α = 1 / max_ω |S − ½| (dimensionless, module doc)
    delay_margin : extra input delay the loop tolerates [s] (module doc; inf without a gain crossover)
    delay_periods : the computation delay of whole samples contained in L
    """

    gm_low: float
    gm_high: float
    pm_deg: float
    wgc: float
    wpc_low: float
    wpc_high: float
    sm: float
    dt: float
    disk_margin: float = math.nan
    delay_margin: float = math.nan
    delay_periods: int = 0

    @property
    def gm_low_db(self) -> float:
        return 20 * math.log10(self.gm_low) if self.gm_low > 0 else -math.inf

    @property
    def gm_high_db(self) -> float:
        return 20 * math.log10(self.gm_high) if math.isfinite(self.gm_high) else math.inf

    def as_dict(self) -> dict[str, float]:
        """Plain floats for JSON manifests (inf stays inf; json writes Infinity)."""
        return {
            "gm_low": self.gm_low, "gm_high": self.gm_high, "gm_low_db": self.gm_low_db,
            "gm_high_db": self.gm_high_db, "pm_deg": self.pm_deg, "wgc_rad_s": self.wgc,
            "wpc_low_rad_s": self.wpc_low, "wpc_high_rad_s": self.wpc_high, "sm": self.sm,
            "disk_margin": self.disk_margin, "delay_margin_s": self.delay_margin,
            "delay_periods": self.delay_periods, "dt": self.dt,
        }


def closed_loop_poles(A, B, K, dt: float = 0.0) -> np.ndarray:
    """Eigenvalues of A − B K (s-plane if ``dt`` = 0, z-plane otherwise), sorted by real part."""
    A, B, K = as_matrix("A", A), as_matrix("B", B), as_matrix("K", K)
    if K.shape != (B.shape[1], A.shape[0]):
        raise ValueError(f"K has shape {K.shape}, expected {(B.shape[1], A.shape[0])}")
    p = np.linalg.eigvals(A - B @ K)
    return p[np.lexsort((p.imag, p.real))]


def is_stable(A, B, K, gain: float = 1.0, dt: float = 0.0) -> bool:
    """Whether eig(A − gain·B K) is stable (open left half-plane, or inside the unit circle if dt > 0)."""
    p = np.linalg.eigvals(A - gain * B @ K)
    return bool(np.all(np.abs(p) < 1.0)) if dt > 0 else bool(np.all(p.real < 0.0))


def _loop_response(A, B, K, dt: float, w: np.ndarray) -> np.ndarray:
    """L at frequencies w [rad/s]: s = jω, or z = e^{jω dt}."""
    n = A.shape[0]
    pts = np.exp(1j * w * dt) if dt > 0 else 1j * w
    mats = pts[:, None, None] * np.eye(n)[None] - A[None]
    rhs = np.broadcast_to(B[None].astype(complex), (len(w), n, 1))
    x = np.linalg.solve(mats, rhs)
    return (K[None] @ x)[:, 0, 0]


def _roots_on_grid(func, w: np.ndarray, vals: np.ndarray) -> list[float]:
    roots = []
    sign = np.sign(vals)
    for i in np.nonzero(sign[:-1] * sign[1:] < 0)[0]:
        try:
            roots.append(scipy.optimize.brentq(func, w[i], w[i + 1], xtol=1e-14, rtol=1e-13))
        except ValueError:
            continue
    return roots


def loop_margins(A, B, K, dt: float = 0.0, n_grid: int = 20000, delay_periods: int = 0) -> Margins:
    """Gain interval, phase, stability, disk and delay margins of L = K (sI − A)⁻¹ B (or the
    z-domain one); ``delay_periods`` only records how many samples of delay L contains.

    Parameters
    ----------
    A : (n, n), B : (n, 1), K : (1, n) — continuous matrices if ``dt`` = 0, else the ZOH-discrete
        Ad, Bd of sample time ``dt`` [s]
    n_grid : frequency grid size before root refinement

    Raises
    ------
    ValueError
        If the system has more than one input, or the nominal loop (k = 1) is unstable.
    """
    A, B, K = as_matrix("A", A), as_matrix("B", B), as_matrix("K", K)
    n = A.shape[0]
    if B.shape != (n, 1) or K.shape != (1, n):
        raise ValueError(f"loop_margins needs a single input: B {B.shape} must be ({n}, 1), K {K.shape} must be (1, {n})")
    if not is_stable(A, B, K, 1.0, dt):
        raise ValueError("loop_margins: the nominal closed loop A − B K is unstable; margins are undefined")
    if dt > 0:
        w_max = math.pi / dt
        w = np.concatenate([np.geomspace(1e-6 * w_max, w_max, n_grid)])
    else:
        scale = max(1.0, np.abs(np.linalg.eigvals(A)).max(), np.abs(np.linalg.eigvals(A - B @ K)).max())
        w = np.geomspace(1e-4 * scale, 1e4 * scale, n_grid)
    Lw = _loop_response(A, B, K, dt, w)

    def L_at(x: float) -> complex:
        return complex(_loop_response(A, B, K, dt, np.array([x]))[0])

    # Phase crossovers: Im L = 0 with Re L < 0 -> critical gain k = -1/Re L.
    w_pc = _roots_on_grid(lambda x: L_at(x).imag, w, Lw.imag)
    if dt > 0:
        w_pc.append(w[-1])  # z = −1: L is real
    crit = []
    for wc in w_pc:
        Lc = L_at(wc)
        if Lc.real < 0 and abs(Lc.imag) <= 1e-8 * max(1.0, abs(Lc)):
            crit.append((-1.0 / Lc.real, wc))
    below = [c for c in crit if c[0] < 1.0]
    above = [c for c in crit if c[0] > 1.0]
    gm_low, wpc_low = max(below) if below else (0.0, math.nan)
    gm_high, wpc_high = min(above) if above else (math.inf, math.nan)

    # Gain crossovers: |L| = 1.
    w_gc = _roots_on_grid(lambda x: abs(L_at(x)) - 1.0, w, np.abs(Lw) - 1.0)
    # 180° + ∠L wrapped to (−180, 180]; its size is the phase change (lag if > 0, lead if < 0)
    # that makes L pass through −1 at this crossover.
    pms = [(abs(math.degrees(np.angle(-L_at(x)))), x) for x in w_gc]
    pm_deg, wgc = min(pms) if pms else (math.nan, math.nan)
    # the phase lag in [0, 2π) that takes L to −1 at each crossover, over its frequency
    lags = [((np.angle(L_at(x)) + math.pi) % (2 * math.pi)) / x for x in w_gc if x > 0]
    delay_margin = min(lags) if lags else math.inf

    sm = _grid_min(lambda x: abs(1.0 + L_at(x)), w, np.abs(1.0 + Lw))
    # balanced disk margin: 1 / max |S − 1/2| = min 2|1 + L| / |1 − L| (1/2 as L → 0 or ∞)
    half_s = np.abs(1.0 - Lw) / (2.0 * np.abs(1.0 + Lw))
    worst = _grid_min(lambda x: -abs(1.0 - L_at(x)) / (2.0 * abs(1.0 + L_at(x))), w, -half_s)
    disk = 1.0 / max(-worst, 0.5)
    return Margins(
        gm_low=float(gm_low), gm_high=float(gm_high), pm_deg=float(pm_deg), wgc=float(wgc),
        wpc_low=float(wpc_low), wpc_high=float(wpc_high), sm=sm, dt=float(dt),
        disk_margin=float(disk), delay_margin=float(delay_margin), delay_periods=int(delay_periods),
    )


def _grid_min(func, w: np.ndarray, values: np.ndarray) -> float:
    """min of ``func`` over the frequencies: the grid's smallest ``values`` refined between its
    neighbours."""
    i = int(np.argmin(values))
    lo, hi = w[max(i - 1, 0)], w[min(i + 1, len(w) - 1)]
    res = scipy.optimize.minimize_scalar(func, bounds=(lo, hi), method="bounded")
    return float(min(values[i], res.fun))


def exclusion_disk(disk_margin: float) -> tuple[float, float] | None:
    """(center, radius) on the real axis of the disk of the Nyquist plane that a loop with
    balanced disk margin α just touches: its diameter is [−1/γ_low, −1/γ_high] with
    γ = (1 ∓ α/2)/(1 ± α/2) the disk's gain margins (module doc). None for α ≥ 2 (the disk
    becomes a half plane) or an undefined α."""
    a = float(disk_margin)
    if not (math.isfinite(a) and 0 < a < 2):
        return None
    g_low, g_high = (1 - a / 2) / (1 + a / 2), (1 + a / 2) / (1 - a / 2)
    left, right = -1.0 / g_low, -1.0 / g_high
    return (left + right) / 2, (right - left) / 2


def nyquist_response(A, B, K, dt: float, n: int = 400) -> tuple[np.ndarray, np.ndarray]:
    """(ω [rad/s], L) of the sampled loop L(e^{jωT}) = K (zI − A)⁻¹ B on ``n`` frequencies from
    10⁻³ π/T to the Nyquist frequency π/T (geometric: the curve's detail is at the high end
    as much as near zero), for a Nyquist plot (the mirror image is L at −ω)."""
    if not dt > 0:
        raise ValueError("nyquist_response is for a sampled loop (dt > 0)")
    A, B, K = as_matrix("A", A), as_matrix("B", B), as_matrix("K", K)
    w = np.geomspace(1e-3 * math.pi / dt, math.pi / dt, n)
    return w, _loop_response(A, B, K, dt, w)


def sampled_margins(loop) -> Margins:
    """Margins of a :class:`designs.loops.SampledLoop` (its computation delay included)."""
    return loop_margins(loop.A, loop.B, loop.K, loop.dt, delay_periods=loop.delay_periods)


def margins(model: LinearModel, K, dt: float | None = None) -> Margins:
    """Margins of u = −K x on ``model`` at its own time base, or of the sampled loop at ``dt`` [s].

    A continuous ``model`` with ``dt`` given is discretized (exact ZOH) first, giving the
    margins of the same gain applied by a sampled controller.
    """
    if dt is not None and not model.is_discrete:
        model = discretize(model, dt)
    elif dt is not None and not np.isclose(dt, model.dt):
        raise ValueError(f"dt={dt} differs from the discrete model's dt={model.dt}")
    return loop_margins(model.A, model.B, K, model.dt)


def integral_margins(design) -> Margins:
    """Margins of an integral LQR loop broken at the plant input, integrators included.

    ``design`` is an :class:`~designs.lqi.IntegralLQRDesign`; the loop is
    L(z) = [Kx Ki] (zI − A_aug)⁻¹ B_aug on the augmented discrete model (plant + error
    integrators), i.e. the loop the :class:`~designs.controllers.LQIController` really closes.
    Using Kx alone would describe a different loop (integrators removed).
    """
    from designs.lqi import augmented_system

    A_aug, B_aug = augmented_system(design.model_d, design.C_track)
    return loop_margins(A_aug, B_aug, design.K, design.dt)


def pid_loop(tuning, model_d: LinearModel, position: str = "x", angle: str = "theta"):
    """(A_ol, B_ol, K_ol) of the cascade PID loop broken at the plant input (ZOH plant at its dt).

    States [plant x; PID ξ] (see :func:`designs.pid.pid_state_space`); the return ratio is
    L(z) = K_ol (zI − A_ol)⁻¹ B_ol and the closed loop is A_ol − B_ol K_ol.
    """
    from designs.pid import pid_state_space

    if not model_d.is_discrete:
        raise ValueError("pid_loop needs the discrete (ZOH) plant model at the controller's sample time")
    for role, name in (("position", position), ("angle", angle)):
        if name not in model_d.state_names:
            raise ValueError(f"{role} {name!r} is not a state {list(model_d.state_names)}")
    Cy = np.eye(model_d.n_x)[[model_d.state_names.index(position), model_d.state_names.index(angle)]]
    Ac, Bc, Cc, Dc = pid_state_space(tuning, model_d.dt)
    n_x, n_c = model_d.n_x, Ac.shape[0]
    A_ol = np.block([[model_d.A, np.zeros((n_x, n_c))], [Bc @ Cy, Ac]])
    B_ol = np.vstack([model_d.B, np.zeros((n_c, model_d.n_u))])
    K_ol = -np.hstack([Dc @ Cy, Cc])
    return A_ol, B_ol, K_ol


def pid_margins(tuning, model_d: LinearModel, position: str = "x", angle: str = "theta") -> Margins:
    """Margins of the sampled cascade PID loop broken at the plant input (see :func:`pid_loop`)."""
    A_ol, B_ol, K_ol = pid_loop(tuning, model_d, position, angle)
    return loop_margins(A_ol, B_ol, K_ol, model_d.dt)
