"""What a real digital control loop adds to the ideal one: the schedule, actuator limits,
computation delay, measurement noise, disturbance profiles and the safe set.

Everything here is plain data with validation; the master loop (:mod:`cosim.master`) samples
the profiles and draws the noise once, before the loop, on the communication grid.

Time grid. With communication step ``h`` and start ``t0`` the k-th communication point is
``t_k = t0 + k * h`` (integer counter, never accumulated). The controller samples every
``m = control_period / h`` communication steps, at ``k = 0, m, 2m, ...``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Mapping, Sequence, Union

import numpy as np

from plants.interface import cartpole_interface

__all__ = [
    "Schedule",
    "Step",
    "Pulse",
    "Sine",
    "SampledNoise",
    "Profile",
    "Signals",
    "DEFAULT_SAFE_SET",
]

#: Default safe set: the cart-pole's, from its description (``plants/cartpole/model.toml``):
#: the pole has fallen when |theta| > pi/2 [rad]. Applied only to the states a plant has;
#: a run of any other plant passes its own (``PlantInterface.safe_bounds()``).
DEFAULT_SAFE_SET: dict[str, tuple[float, float]] = cartpole_interface().safe_bounds()

_RATIO_TOL = 1e-9


def _finite(owner: str, name: str, value: float) -> float:
    """``value`` as a float; ValueError naming ``owner.name`` unless it is a finite number."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise ValueError(f"{owner}.{name} must be a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise ValueError(f"{owner}.{name} must be finite, got {value!r}")
    return value


def _positive_finite(owner: str, name: str, value: float) -> float:
    """As :func:`_finite`, and > 0."""
    value = _finite(owner, name, value)
    if not value > 0:
        raise ValueError(f"{owner}.{name} must be finite and > 0, got {value!r}")
    return value


def _integer_ratio(numerator: float, denominator: float) -> int | None:
    """``round(numerator / denominator)`` if the ratio is an integer to 1e-9 relative, else None."""
    ratio = numerator / denominator
    n = round(ratio)
    if n >= 1 and abs(ratio - n) <= _RATIO_TOL * max(1.0, abs(ratio)):
        return int(n)
    return None


@dataclass(frozen=True)
class Schedule:
    """The time grid of a run.

    Parameters
    ----------
    duration : length of the run [s]; an integer multiple of ``comm_step``
    control_period : controller sample period [s]; an integer multiple of ``comm_step``
    comm_step : communication step of the FMU (one ``doStep``) [s]
    start : start time [s]

    The run has ``n_steps = duration / comm_step`` communication steps and
    ``n_steps + 1`` recorded samples; the controller samples at ``k = 0, m, 2m, ... < n_steps``
    with ``m = steps_per_control``.
    """

    duration: float
    control_period: float
    comm_step: float
    start: float = 0.0

    def __post_init__(self) -> None:
        for name in ("duration", "control_period", "comm_step"):
            object.__setattr__(self, name, _positive_finite("Schedule", name, getattr(self, name)))
        object.__setattr__(self, "start", _finite("Schedule", "start", self.start))
        if _integer_ratio(self.control_period, self.comm_step) is None:
            raise ValueError(
                f"Schedule.control_period ({self.control_period} s) must be an integer multiple "
                f"of Schedule.comm_step ({self.comm_step} s); ratio is "
                f"{self.control_period / self.comm_step:.12g}"
            )
        if _integer_ratio(self.duration, self.comm_step) is None:
            raise ValueError(
                f"Schedule.duration ({self.duration} s) must be an integer multiple of "
                f"Schedule.comm_step ({self.comm_step} s); ratio is "
                f"{self.duration / self.comm_step:.12g}"
            )

    @property
    def steps_per_control(self) -> int:
        """Communication steps per controller period, m >= 1."""
        return _integer_ratio(self.control_period, self.comm_step)  # type: ignore[return-value]

    @property
    def n_steps(self) -> int:
        """Number of communication steps (``doStep`` calls) of a complete run."""
        return _integer_ratio(self.duration, self.comm_step)  # type: ignore[return-value]

    @property
    def n_control(self) -> int:
        """Number of controller samples of a complete run, ceil(n_steps / m)."""
        return -(-self.n_steps // self.steps_per_control)

    @property
    def stop(self) -> float:
        """Stop time [s], ``start + n_steps * comm_step``."""
        return self.start + self.n_steps * self.comm_step

    def times(self) -> np.ndarray:
        """Communication points ``start + k * comm_step`` for k = 0..n_steps, shape (n_steps + 1,)."""
        return self.start + np.arange(self.n_steps + 1) * self.comm_step

    def as_dict(self) -> dict[str, float]:
        return {
            "duration": self.duration,
            "control_period": self.control_period,
            "comm_step": self.comm_step,
            "start": self.start,
        }


# --------------------------------------------------------------------------- profiles
# A profile is a function of time sampled on the communication grid; the FMU input holds the
# sampled value over each communication step (zero-order hold).


@dataclass(frozen=True)
class Step:
    """``initial`` before ``time`` [s], ``initial + amplitude`` from ``time`` on."""

    time: float
    amplitude: float
    initial: float = 0.0

    def __post_init__(self) -> None:
        for name in ("time", "amplitude", "initial"):
            object.__setattr__(self, name, _finite("Step", name, getattr(self, name)))

    def sample(self, t: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
        """Values at the times ``t`` [s], shape of ``t``."""
        return np.where(t >= self.time, self.initial + self.amplitude, self.initial)

    def as_dict(self) -> dict:
        return {"kind": "step", "time": self.time, "amplitude": self.amplitude, "initial": self.initial}


@dataclass(frozen=True)
class Pulse:
    """``amplitude`` on ``start <= t < start + duration`` [s], 0 elsewhere."""

    start: float
    duration: float
    amplitude: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "start", _finite("Pulse", "start", self.start))
        object.__setattr__(self, "duration", _positive_finite("Pulse", "duration", self.duration))
        object.__setattr__(self, "amplitude", _finite("Pulse", "amplitude", self.amplitude))

    def sample(self, t: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
        on = (t >= self.start) & (t < self.start + self.duration)
        return np.where(on, self.amplitude, 0.0)

    def as_dict(self) -> dict:
        return {"kind": "pulse", "start": self.start, "duration": self.duration, "amplitude": self.amplitude}


@dataclass(frozen=True)
class Sine:
    """``offset + amplitude * sin(2 pi frequency (t - start) + phase)`` for t >= start, 0 before.

    ``frequency`` in [Hz], ``phase`` in [rad].
    """

    amplitude: float
    frequency: float
    phase: float = 0.0
    offset: float = 0.0
    start: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "amplitude", _finite("Sine", "amplitude", self.amplitude))
        object.__setattr__(self, "frequency", _positive_finite("Sine", "frequency", self.frequency))
        for name in ("phase", "offset", "start"):
            object.__setattr__(self, name, _finite("Sine", name, getattr(self, name)))

    def sample(self, t: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
        wave = self.offset + self.amplitude * np.sin(2 * np.pi * self.frequency * (t - self.start) + self.phase)
        return np.where(t >= self.start, wave, 0.0)

    def as_dict(self) -> dict:
        return {"kind": "sine", "amplitude": self.amplitude, "frequency": self.frequency,
                "phase": self.phase, "offset": self.offset, "start": self.start}


@dataclass(frozen=True)
class SampledNoise:
    """Zero-mean Gaussian noise of standard deviation ``std``, held for ``period`` [s].

    A new value is drawn at ``start + i * period`` (i = 0, 1, ...) and held until the next;
    the value is 0 before ``start``. Draws come from the Generator the master loop derives
    from ``Signals.seed`` for this input, so a run is reproduced by its seed.
    """

    std: float
    period: float
    start: float = 0.0

    def __post_init__(self) -> None:
        std = _finite("SampledNoise", "std", self.std)
        if std < 0:
            raise ValueError(f"SampledNoise.std must be >= 0, got {std!r}")
        object.__setattr__(self, "std", std)
        object.__setattr__(self, "period", _positive_finite("SampledNoise", "period", self.period))
        object.__setattr__(self, "start", _finite("SampledNoise", "start", self.start))

    def sample(self, t: np.ndarray, rng: np.random.Generator | None = None) -> np.ndarray:
        if rng is None:
            raise ValueError("SampledNoise.sample needs a numpy Generator (rng)")
        t = np.asarray(t, dtype=float)
        # Small tolerance so that t = start + i*period computed on another grid lands on i.
        idx = np.floor((t - self.start) / self.period + 1e-9).astype(np.int64)
        n_draws = int(idx.max()) + 1 if idx.size and idx.max() >= 0 else 0
        draws = self.std * rng.standard_normal(n_draws)
        out = np.zeros_like(t)
        after = idx >= 0
        out[after] = draws[idx[after]]
        return out

    def as_dict(self) -> dict:
        return {"kind": "sampled_noise", "std": self.std, "period": self.period, "start": self.start}


Profile = Union[Step, Pulse, Sine, SampledNoise]
_PROFILE_TYPES = (Step, Pulse, Sine, SampledNoise)


def _bounds(owner: str, name: str, value) -> tuple[float, float]:
    """A bound given as ``b`` (meaning [-b, b]) or as ``(lo, hi)``."""
    if isinstance(value, (int, float, np.floating, np.integer)) and not isinstance(value, bool):
        b = float(value)
        if not b > 0:
            raise ValueError(f"{owner}[{name!r}] must be > 0 (the bound |value| <= b), got {value!r}")
        return (-b, b)
    try:
        lo, hi = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"{owner}[{name!r}] must be a number b (|value| <= b) or a pair (lo, hi), got {value!r}") from None
    if math.isnan(lo) or math.isnan(hi) or not lo < hi:
        raise ValueError(f"{owner}[{name!r}] must satisfy lo < hi, got ({lo}, {hi})")
    return (lo, hi)


@dataclass(frozen=True)
class Signals:
    """Imperfections of the loop between controller and plant.

    Parameters
    ----------
    noise_std : measurement noise standard deviation per output name, e.g.
        ``{"x": 1e-3, "theta": 2e-3}`` [unit of the output]; outputs not named are noiseless.
        White Gaussian noise is added to every recorded sample; the controller reads it at its
        sample instants.
    seed : seed of all random draws of a run (measurement noise and ``SampledNoise``
        disturbances); children of ``numpy.random.SeedSequence(seed)`` feed independent
        Generators: child 0 the measurement noise, child i+1 the i-th disturbance input in
        sorted name order.
    disturbances : profile (or list of profiles, summed) per FMU disturbance input name, e.g.
        ``{"F_dist": Pulse(start=1.0, duration=0.1, amplitude=5.0)}`` [N].
    u_max : actuator saturation, ``|u| <= u_max`` per control input (scalar or one per input);
        None = unlimited [unit of the input, N for the cart-pole].
    rate_limit : slew limit of the applied input [unit/s]; at each controller sample the
        applied input moves towards the (saturated) command by at most
        ``rate_limit * control_period``; None = unlimited.
    delay_periods : computation delay in controller periods (0 or more): the command computed
        at sample j reaches the plant at sample j + delay_periods.
    u_initial : input held before the first command reaches the plant (with a delay), scalar or
        one per control input; default 0. It is also the start of the rate limiter, so it must
        satisfy ``|u_initial| <= u_max`` (ValueError otherwise).
    safe_set : bounds per state name, ``b`` for ``|x| <= b`` or ``(lo, hi)``; the run stops and
        is marked failed when a state leaves them. None = :data:`DEFAULT_SAFE_SET` for the
        states the plant has (|theta| <= pi/2); ``{}`` = no safe set.
    """

    noise_std: Mapping[str, float] = field(default_factory=dict)
    seed: int = 0
    disturbances: Mapping[str, Union[Profile, Sequence[Profile]]] = field(default_factory=dict)
    u_max: float | Sequence[float] | None = None
    rate_limit: float | Sequence[float] | None = None
    delay_periods: int = 0
    u_initial: float | Sequence[float] = 0.0
    safe_set: Mapping[str, float | tuple[float, float]] | None = None

    def __post_init__(self) -> None:
        noise = {}
        for name, std in dict(self.noise_std).items():
            value = _finite("Signals.noise_std", repr(name), std)
            if value < 0:
                raise ValueError(f"Signals.noise_std[{name!r}] must be >= 0, got {std!r}")
            noise[str(name)] = value
        object.__setattr__(self, "noise_std", noise)

        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise ValueError(f"Signals.seed must be a non-negative integer, got {self.seed!r}")
        object.__setattr__(self, "seed", int(self.seed))

        dist = {}
        for name, prof in dict(self.disturbances).items():
            profiles = (prof,) if isinstance(prof, _PROFILE_TYPES) else tuple(prof) if isinstance(prof, (list, tuple)) else None
            if not profiles or not all(isinstance(p, _PROFILE_TYPES) for p in profiles):
                raise ValueError(
                    f"Signals.disturbances[{name!r}] must be a Step, Pulse, Sine or SampledNoise "
                    f"(or a list of them), got {prof!r}"
                )
            dist[str(name)] = profiles
        object.__setattr__(self, "disturbances", dist)

        for name in ("u_max", "rate_limit"):
            value = getattr(self, name)
            if value is None:
                continue
            arr = np.atleast_1d(np.asarray(value, dtype=float))
            if arr.ndim != 1 or arr.size == 0 or np.any(~np.isfinite(arr)) or np.any(arr <= 0):
                raise ValueError(f"Signals.{name} must be None or positive finite number(s), got {value!r}")
            object.__setattr__(self, name, tuple(arr.tolist()) if arr.size > 1 else float(arr[0]))

        if isinstance(self.delay_periods, bool) or not isinstance(self.delay_periods, (int, np.integer)) or self.delay_periods < 0:
            raise ValueError(f"Signals.delay_periods must be an integer >= 0, got {self.delay_periods!r}")
        object.__setattr__(self, "delay_periods", int(self.delay_periods))

        u0 = np.atleast_1d(np.asarray(self.u_initial, dtype=float))
        if u0.ndim != 1 or u0.size == 0 or np.any(~np.isfinite(u0)):
            raise ValueError(f"Signals.u_initial must be finite number(s), got {self.u_initial!r}")
        object.__setattr__(self, "u_initial", tuple(u0.tolist()) if u0.size > 1 else float(u0[0]))
        if self.u_max is not None:
            # the rate limiter starts from u_initial: beyond the saturation it would walk the
            # applied input back at the slew rate, outside |u| <= u_max for several periods
            bound = np.atleast_1d(np.asarray(self.u_max, dtype=float))
            if u0.size == bound.size or 1 in (u0.size, bound.size):
                if np.any(np.abs(u0) > bound):
                    raise ValueError(f"Signals.u_initial = {self.u_initial!r} is outside the saturation "
                                     f"|u| <= u_max = {self.u_max!r}; allowed: |u_initial| <= u_max")

        if self.safe_set is not None:
            object.__setattr__(
                self, "safe_set",
                {str(n): _bounds("Signals.safe_set", n, b) for n, b in dict(self.safe_set).items()},
            )

    # ------------------------------------------------------------------ resolution
    def resolved_safe_set(self, state_names: Sequence[str]) -> dict[str, tuple[float, float]]:
        """The safe set for a plant with these states; names must be states of the plant."""
        if self.safe_set is None:
            return {n: b for n, b in DEFAULT_SAFE_SET.items() if n in state_names}
        unknown = [n for n in self.safe_set if n not in state_names]
        if unknown:
            raise ValueError(f"Signals.safe_set names {unknown} that are not plant states {list(state_names)}")
        return dict(self.safe_set)

    def per_input(self, name: str, n_u: int) -> np.ndarray | None:
        """``u_max``, ``rate_limit`` or ``u_initial`` broadcast to shape (n_u,) (None stays None)."""
        value = getattr(self, name)
        if value is None:
            return None
        arr = np.atleast_1d(np.asarray(value, dtype=float))
        if arr.size == 1:
            return np.full(n_u, float(arr[0]))
        if arr.size != n_u:
            raise ValueError(f"Signals.{name} has {arr.size} values but the plant has {n_u} control input(s)")
        return arr.copy()

    def measurement_noise(self, output_names: Sequence[str], n_samples: int) -> np.ndarray:
        """Noise for every recorded sample, shape (n_samples, n_y); exact zeros for noiseless outputs."""
        unknown = [n for n in self.noise_std if n not in output_names]
        if unknown:
            raise ValueError(f"Signals.noise_std names {unknown} that are not measured outputs {list(output_names)}")
        std = np.array([self.noise_std.get(n, 0.0) for n in output_names])
        noise = np.zeros((n_samples, len(output_names)))
        if np.any(std > 0):
            rng = np.random.default_rng(self._seed_children(1)[0])
            draws = rng.standard_normal((n_samples, len(output_names)))
            noise[:, std > 0] = (draws * std)[:, std > 0]
        return noise

    def disturbance_table(self, disturbance_names: Sequence[str], t: np.ndarray) -> np.ndarray:
        """Disturbance inputs sampled at the times ``t`` [s], shape (len(t), n_d)."""
        unknown = [n for n in self.disturbances if n not in disturbance_names]
        if unknown:
            raise ValueError(
                f"Signals.disturbances names {unknown} that are not disturbance inputs of the plant "
                f"{list(disturbance_names)}"
            )
        table = np.zeros((len(t), len(disturbance_names)))
        order = sorted(self.disturbances)
        children = self._seed_children(1 + len(order))
        for i, name in enumerate(order):
            rng = np.random.default_rng(children[1 + i])
            col = disturbance_names.index(name)
            for prof in self.disturbances[name]:
                table[:, col] += prof.sample(t, rng)
        return table

    def _seed_children(self, n: int) -> list[np.random.SeedSequence]:
        return np.random.SeedSequence(self.seed).spawn(n)

    def as_dict(self) -> dict:
        """JSON-serializable description (recorded in the trajectory's meta)."""
        return {
            "noise_std": dict(self.noise_std),
            "seed": self.seed,
            "disturbances": {n: [p.as_dict() for p in ps] for n, ps in self.disturbances.items()},
            "u_max": self.u_max,
            "rate_limit": self.rate_limit,
            "delay_periods": self.delay_periods,
            "u_initial": self.u_initial,
            "safe_set": None if self.safe_set is None else {n: list(b) for n, b in self.safe_set.items()},
        }
