"""linearize_fmu, trim_fmu and the designs on plants shaped as Modelica tools export them.

The DC-motor cart-pole (tests/fixtures/motor_cartpole) has five local states with structured
names, the pole angle from the hanging position (upright at phi = pi), a voltage input and
outputs y[1], y[2]; the Van der Pol fixture has no input.
"""

from __future__ import annotations

import ctypes
import logging
import shutil
import tempfile

import control
import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Model

from designs import discretize, dlqr, kalman, lqi, place
from designs.linearize import linearize_fmu, trim_fmu

STATES = ("prismatic.s", "prismatic.v", "revolute.phi", "revolute.w", "motor.i")
UPRIGHT = np.array([0.0, 0.0, np.pi, 0.0, 0.0])
P = {"cart.m": 1.0, "cart.d": 0.1, "pendulum.m": 0.1, "pendulum.l": 0.5, "pendulum.J": 0.002,
     "revolute.d": 0.001, "motor.R": 1.0, "motor.L": 0.01, "motor.k": 0.05, "pulley.r": 0.05, "g": 9.81}


def upright_jacobian(p=P) -> tuple[np.ndarray, np.ndarray]:
    """A, B of the motor cart-pole at phi = pi by hand (cos phi = -1, sin phi = 0):
    M_ [a; alpha] = [F − d v; −d_r w + m g l (phi − pi)], M_ = [[M+m, m l], [m l, m l² + J]],
    F = (k/r) i, L di/dt = u − R i − (k/r) v."""
    M, m, l, J, g = p["cart.m"], p["pendulum.m"], p["pendulum.l"], p["pendulum.J"], p["g"]
    kr = p["motor.k"] / p["pulley.r"]
    mass = np.array([[M + m, m * l], [m * l, m * l * l + J]])
    # generalized forces as linear functions of (s, v, phi, w, i)
    forces = np.array([[0.0, -p["cart.d"], 0.0, 0.0, kr],
                       [0.0, 0.0, m * g * l, -p["revolute.d"], 0.0]])
    acc = np.linalg.solve(mass, forces)
    A = np.zeros((5, 5))
    A[0, 1] = A[2, 3] = 1.0
    A[1], A[3] = acc
    A[4] = [0.0, -kr / p["motor.L"], 0.0, 0.0, -p["motor.R"] / p["motor.L"]]
    B = np.array([[0.0], [0.0], [0.0], [0.0], [1.0 / p["motor.L"]]])
    return A, B


def central_differences(fmu_path, x0, u0, h=1e-6) -> tuple[np.ndarray, np.ndarray]:
    """A, B by central differences of fmi2GetDerivatives, written here with fmpy only."""
    md = read_model_description(str(fmu_path))
    workdir = tempfile.mkdtemp()
    fmu = FMU2Model(guid=md.guid, unzipDirectory=extract(str(fmu_path), unzipdir=workdir),
                    modelIdentifier=md.modelExchange.modelIdentifier, instanceName="cd")
    vr = {v.name: v.valueReference for v in md.modelVariables}
    order = [d.variable.derivative.name for d in md.derivatives]
    assert order == list(STATES)
    try:
        fmu.instantiate()
        fmu.setupExperiment(startTime=0.0)
        fmu.enterInitializationMode()
        fmu.exitInitializationMode()
        fmu.enterContinuousTimeMode()

        xs, dxs = (ctypes.c_double * 5)(), (ctypes.c_double * 5)()

        def f(x, u):
            xs[:] = [float(v) for v in x]
            fmu.setContinuousStates(xs, 5)
            fmu.setReal([vr["u"]], [float(u)])
            fmu.getDerivatives(dxs, 5)
            return np.array(dxs[:])

        A = np.column_stack([(f(x0 + h * e, u0) - f(x0 - h * e, u0)) / (2 * h) for e in np.eye(5)])
        B = ((f(x0, u0 + h) - f(x0, u0 - h)) / (2 * h)).reshape(5, 1)
        fmu.terminate()
        fmu.freeInstance()
    finally:
        shutil.rmtree(workdir, ignore_errors=True)
    return A, B


def test_motor_fmu_is_shaped_like_a_modelica_export(motor_fmu):
    md = read_model_description(str(motor_fmu))
    by_name = {v.name: v for v in md.modelVariables}
    assert [d.variable.derivative.name for d in md.derivatives] == list(STATES)
    assert all(by_name[s].causality == "local" for s in STATES)
    assert [v.name for v in md.outputs and [o.variable for o in md.outputs]] == ["y[1]", "y[2]"]
    assert by_name["u"].causality == "input" and by_name["u"].unit == "V"
    assert md.modelExchange.providesDirectionalDerivative and md.coSimulation is not None


def test_motor_linearization_equals_the_hand_jacobian_and_central_differences(motor_fmu):
    lin = linearize_fmu(motor_fmu, states=STATES, inputs=("u",), outputs=STATES + ("y[1]", "y[2]"), x_op=UPRIGHT)
    A_hand, B_hand = upright_jacobian()
    np.testing.assert_allclose(lin.A, A_hand, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(lin.B, B_hand, rtol=1e-12, atol=1e-12)
    # y[1] = s, y[2] = phi: C selects them, D = 0, from the FMU's directional derivatives
    np.testing.assert_array_equal(lin.C[5:], np.eye(5)[[0, 2]])
    np.testing.assert_array_equal(lin.D, np.zeros((7, 1)))
    A_cd, B_cd = central_differences(motor_fmu, UPRIGHT, 0.0)
    np.testing.assert_allclose(lin.A, A_cd, rtol=1e-7, atol=1e-6)
    np.testing.assert_allclose(lin.B, B_cd, rtol=1e-7, atol=1e-6)
    # upright is unstable: exactly one eigenvalue in the right half plane, the pendulum's
    eig = np.linalg.eigvals(lin.A)
    assert np.sum(eig.real > 1e-9) == 1
    np.testing.assert_allclose(np.sort_complex(eig), np.sort_complex(np.linalg.eigvals(A_hand)), atol=1e-9)


def test_motor_lqr_gain_equals_the_one_from_central_differences(motor_fmu):
    Q = np.diag(1 / np.array([0.5, 2.0, 0.1, 1.0, 12.0]) ** 2)
    R = np.array([[1 / 144]])
    lin = linearize_fmu(motor_fmu, states=STATES, inputs=("u",), x_op=UPRIGHT)
    A_cd, B_cd = central_differences(motor_fmu, UPRIGHT, 0.0)
    K = dlqr(*_zoh(lin.A, lin.B, 0.01), Q, R, dt=0.01).K
    K_cd, _, _ = control.dlqr(*_zoh(A_cd, B_cd, 0.01), Q, R)
    np.testing.assert_allclose(K, K_cd, rtol=1e-6, atol=1e-6)


def _zoh(A, B, dt):
    sysd = control.c2d(control.ss(A, B, np.eye(A.shape[0]), 0), dt, method="zoh")
    return np.asarray(sysd.A), np.asarray(sysd.B)


def test_designs_work_on_the_five_state_model(motor_fmu):
    lin = linearize_fmu(motor_fmu, states=STATES, inputs=("u",), outputs=STATES + ("y[1]", "y[2]"), x_op=UPRIGHT)
    lin_d = discretize(lin, 0.01)
    Q = np.diag(1 / np.array([0.5, 2.0, 0.1, 1.0, 12.0]) ** 2)
    R = np.array([[1 / 144]])
    for design in (dlqr(lin_d.A, lin_d.B, Q, R, dt=0.01),
                   lqi(lin, Q, R, 10.0, dt=0.01, tracked=("prismatic.s",)),
                   place(lin_d.A, lin_d.B, np.exp(0.01 * np.array([-3 + 2j, -3 - 2j, -5, -8, -120])), dt=0.01)):
        assert np.all(np.abs(design.poles) < 1)
    kf = kalman(lin_d, [1e-6, 1e-6], force_noise_var=1.0, measured=("y[1]", "y[2]"), force_input="u")
    assert kf.model_d.output_names == ("y[1]", "y[2]")
    assert np.all(np.abs(kf.poles) < 1)


def test_trim_finds_the_equilibrium_and_reports_the_residual(motor_fmu, cartpole_fmu):
    u, residual, _ = trim_fmu(motor_fmu, STATES, ("u",), UPRIGHT)
    assert abs(u[0]) < 1e-9 and residual < 1e-12
    # a tilted pole is no equilibrium for any voltage: the residual says by how much (g sin/…)
    _, residual, worst = trim_fmu(motor_fmu, STATES, ("u",), [0, 0, np.pi - 0.1, 0, 0])
    assert worst == "revolute.w" and residual > 0.1
    # with an input given, only the residual is evaluated: L di/dt = u at rest
    u, residual, worst = trim_fmu(motor_fmu, STATES, ("u",), UPRIGHT, u_guess=[2.0], solve=False)
    assert u[0] == 2.0 and worst == "motor.i" and residual == pytest.approx(2.0 / P["motor.L"], rel=1e-12)
    # the cart-pole pushed by 2 N at rest: its largest derivative is the CasADi twin's
    from plants import cartpole_model
    from plants.params import CartPoleParams

    _, residual, worst = trim_fmu(cartpole_fmu, ("x", "v", "theta", "omega"), ("F",), np.zeros(4), u_guess=[2.0],
                                  solve=False)
    twin = np.asarray(cartpole_model().rhs(np.zeros(4), [2.0, 0.0, 0.0], CartPoleParams().as_vector())).ravel()
    assert worst == ("x", "v", "theta", "omega")[int(np.argmax(np.abs(twin)))]
    assert residual == pytest.approx(np.abs(twin).max(), rel=1e-12)


def test_an_fmu_without_inputs_linearizes_to_an_empty_B_and_lqr_refuses(vanderpol_fmu):
    lin = linearize_fmu(vanderpol_fmu, states=("x1", "x2"), inputs=(), parameters={"mu": 0.7})
    np.testing.assert_allclose(lin.A, [[0.0, 1.0], [-1.0, 0.7]], atol=1e-12)
    assert lin.B.shape == (2, 0) and lin.u_op.shape == (0,)
    with pytest.raises(ValueError, match="no input, so there is no gain"):
        dlqr(np.eye(2), lin.B, np.eye(2), np.zeros((0, 0)))


def test_the_first_error_is_the_one_raised(cartpole_fmu, caplog):
    """Derivatives that overflow make the FMU refuse; freeing it then fails too (Terminate is not
    allowed after an error): the caller sees the derivatives' error, the clean-up one is logged."""
    from fmpy.fmi1 import FMICallException

    with caplog.at_level(logging.WARNING), pytest.raises(FMICallException, match="GetDerivatives"):
        linearize_fmu(cartpole_fmu, states=("x", "v", "theta", "omega"), inputs=("F",),
                      x_op=[0.0, 1e308, 1.0, 1e308], method="finite-difference")
    assert any("Terminate" in r.getMessage() for r in caplog.records)


def test_casadi_fmu_import_gives_the_fmu_derivatives_in_design_order(motor_fmu):
    """designs.fmu_casadi: CasADi's DaeBuilder on the unzipped FMU, states in the order asked."""
    from designs.fmu_casadi import fmu_model

    order = ("revolute.phi", "prismatic.s", "motor.i", "revolute.w", "prismatic.v")
    model = fmu_model(motor_fmu, order, ("u",))
    perm = [STATES.index(n) for n in order]
    rng = np.random.default_rng(3)
    with _Me(motor_fmu) as f:
        for _ in range(5):
            x = UPRIGHT + rng.uniform(-0.5, 0.5, 5)
            u = rng.uniform(-12, 12)
            np.testing.assert_allclose(model.rhs(x[perm], [u]), f(x, u)[perm], rtol=1e-12, atol=1e-12)
    A, B = model.jacobians(UPRIGHT[perm], [0.0])
    A_hand, B_hand = upright_jacobian()
    np.testing.assert_allclose(A, A_hand[np.ix_(perm, perm)], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(B, B_hand[perm], rtol=1e-9, atol=1e-9)
    with pytest.raises(ValueError, match="continuous states"):
        fmu_model(motor_fmu, ("prismatic.s",), ("u",))


class _Me:
    """f(x, u) of the motor FMU through fmpy's Model Exchange calls (independent of designs)."""

    def __init__(self, fmu_path):
        self.path = fmu_path

    def __enter__(self):
        md = read_model_description(str(self.path))
        self.workdir = tempfile.mkdtemp()
        self.fmu = FMU2Model(guid=md.guid, unzipDirectory=extract(str(self.path), unzipdir=self.workdir),
                             modelIdentifier=md.modelExchange.modelIdentifier, instanceName="me")
        self.vr_u = next(v.valueReference for v in md.modelVariables if v.name == "u")
        self.fmu.instantiate()
        self.fmu.setupExperiment(startTime=0.0)
        self.fmu.enterInitializationMode()
        self.fmu.exitInitializationMode()
        self.fmu.enterContinuousTimeMode()
        self.xs, self.dxs = (ctypes.c_double * 5)(), (ctypes.c_double * 5)()
        return self

    def __call__(self, x, u):
        self.xs[:] = [float(v) for v in x]
        self.fmu.setContinuousStates(self.xs, 5)
        self.fmu.setReal([self.vr_u], [float(u)])
        self.fmu.getDerivatives(self.dxs, 5)
        return np.array(self.dxs[:])

    def __exit__(self, *exc):
        self.fmu.terminate()
        self.fmu.freeInstance()
        shutil.rmtree(self.workdir, ignore_errors=True)
