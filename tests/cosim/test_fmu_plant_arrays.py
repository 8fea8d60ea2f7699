"""FmuPlant and the master loop on FMI 3 array variables (tests/fixtures/fmi3_arrays).

ArrayStateSpace: der(x) = A x + B u, y = x[1] + 2 x[3], x a local array of 3, u an input array
of 2, its Co-Simulation an RK4 on sub-steps of at most 1 ms. Every trajectory is checked
against the exact zero-order-hold solution (the matrix exponential of [[A, B], [0, 0]]) with
A and B read from modelDescription.xml.
"""

from __future__ import annotations


import numpy as np
import pytest
from scipy.linalg import expm

from cosim import ControlStep, FmuPlant, Schedule, Signals, Step, run_closed_loop
from cosim.protocol import StatelessObserveMixin

#: RK4 on 1 ms sub-steps against the exact solution, over a few seconds of these dynamics
RK4_TOL = 1e-10




def zoh(A, B, x0, u, T: float) -> np.ndarray:
    """x(T) of der(x) = A x + B u with u held: the exponential of the augmented matrix."""
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = A, B
    return (expm(M * T) @ np.concatenate([x0, u]))[:n]


class Constant(StatelessObserveMixin):
    def __init__(self, u) -> None:
        self.u = np.asarray(u, dtype=float)

    def reset(self) -> None:
        pass

    def step(self, t, y):
        return ControlStep(u=self.u)


def test_a_whole_array_stands_for_its_elements(array_fmu, declared):
    with FmuPlant(array_fmu, states=("x",), control_input="u", disturbance_inputs=(), outputs=("y", "x")) as p:
        assert p.state_names == ("x[1]", "x[2]", "x[3]")
        assert p.input_names == ("u[1]", "u[2]")
        assert p.output_names == ("y", "x[1]", "x[2]", "x[3]")
        p.reset()
        x_start = declared(array_fmu, "x")
        np.testing.assert_array_equal(p.states(), x_start)
        assert p.outputs() == pytest.approx([x_start[0] + 2 * x_start[2], *x_start], abs=0)


def test_elements_in_any_order_and_x0_before_initialization(array_fmu):
    with FmuPlant(array_fmu, states=("x[3]", "x[1]", "x[2]"), control_input="u[2]", disturbance_inputs=(),
                  outputs=("x[2]", "y")) as p:
        p.reset(x0=[3.0, 1.0, 2.0])
        assert p.states() == [3.0, 1.0, 2.0]
        assert p.get_many(["x"]) == [1.0, 2.0, 3.0]
        assert p.outputs() == [2.0, 1.0 + 2 * 3.0]
        hot = p.hot_path()
        assert hot.read() == [3.0, 1.0, 2.0, 1.0 + 2 * 3.0]   # read_names: states, then y


def test_closed_loop_with_input_elements_matches_the_exact_solution(array_fmu, declared):
    """u[1] from the controller, u[2] a disturbance step: each reaches the FMU with its array."""
    A, B = declared(array_fmu, "A"), declared(array_fmu, "B")
    x0 = np.array([0.5, 0.2, -0.1])
    with FmuPlant(array_fmu, states=("x",), control_input="u[1]", disturbance_inputs=("u[2]",),
                  outputs=("y",)) as p:
        sched = Schedule(duration=2.0, control_period=0.05, comm_step=0.01)
        sig = Signals(disturbances={"u[2]": Step(time=1.0, amplitude=-0.5)})
        traj = run_closed_loop(p, Constant([0.8]), sched, sig, x0=x0)
    assert traj.success, traj.failure_reason
    assert traj.names["state_names"] == ("x[1]", "x[2]", "x[3]") and traj.names["disturbance_names"] == ("u[2]",)
    x = x0
    expected = [x0]
    for k in range(1, traj.t.size):
        u = [0.8, -0.5 if traj.t[k - 1] >= 1.0 - 1e-12 else 0.0]
        x = zoh(A, B, x, u, 0.01)
        expected.append(x)
    np.testing.assert_allclose(traj.x, expected, rtol=0, atol=RK4_TOL)
    np.testing.assert_allclose(traj.y[:, 0], traj.x[:, 0] + 2 * traj.x[:, 2], rtol=0, atol=1e-15)


def test_an_input_element_leaves_the_rest_of_its_array_alone(array_fmu, declared):
    """Only u[2] is named: u[1] keeps its start value (0) and set() of u[1] is kept by the hot path."""
    A, B = declared(array_fmu, "A"), declared(array_fmu, "B")
    with FmuPlant(array_fmu, states=("x",), control_input="u[2]", disturbance_inputs=()) as p:
        p.reset(x0=[0.0, 0.0, 0.0], inputs=[1.5])
        assert p.get_many(["u"]) == [0.0, 1.5]
        p.set("u[1]", -2.0)
        assert p.get_many(["u[1]", "u[2]"]) == [-2.0, 1.5]
        hot = p.hot_path()
        hot.inputs[0] = 0.25          # u[2]
        assert hot.set_inputs() == 0
        assert p.get_many(["u"]) == [-2.0, 0.25]
        assert hot.do_step(0.0, 0.1) == 0
        np.testing.assert_allclose(hot.read(), zoh(A, B, np.zeros(3), [-2.0, 0.25], 0.1), rtol=0, atol=RK4_TOL)


def test_array_parameters_by_element(array_fmu, declared):
    A, B = declared(array_fmu, "A"), declared(array_fmu, "B")
    A[0, 1], B[2, 1] = 5.0, -4.0
    with FmuPlant(array_fmu, states=("x",), control_input="u", disturbance_inputs=(),
                  parameters={"A[1,2]": 5.0}) as p:
        p.reset(x0=[0.1, 0.2, 0.3], parameters={"B[3,2]": -4.0}, inputs=[0.5, 1.0])
        p.do_step(0.0, 0.5)
        np.testing.assert_allclose(p.states(), zoh(A, B, np.array([0.1, 0.2, 0.3]), [0.5, 1.0], 0.5),
                                   rtol=0, atol=RK4_TOL)
        assert p.parameters["A[1,2]"] == 5.0 and p.parameters["B[3,2]"] == -4.0


@pytest.mark.parametrize("kwargs, pattern", [
    ({"states": ("x[1]", "x[2]", "x[4]")}, r"'x\[4\]' \(argument states\) is not an element of the array 'x' "
                                           r"of 3 values; its elements are x\[1\] … x\[3\]"),
    ({"states": ("x[0]",)}, r"'x\[0\]' \(argument states\) is not an element of the array 'x'"),
    ({"outputs": ("y[1]",)}, r"no variable named 'y\[1\]' \(argument outputs\)"),
    ({"control_input": "u[3]"}, r"'u\[3\]' \(argument control_input\) is not an element of the array 'u'"),
    ({"control_input": "x[1]"}, r"'x\[1\]' \(argument control_input\) has causality 'local', expected 'input'"),
    ({"states": ("x", "x[2]")}, r"states repeats a name"),
    ({"control_input": "u[1]", "disturbance_inputs": ("u",)}, r"\['u\[1\]'\] named both"),
    ({"parameters": {"A[4,1]": 1.0}}, r"'A\[4,1\]' \(argument parameters\) is not an element of the array 'A'"),
])
def test_bad_elements_are_named(array_fmu, kwargs, pattern):
    args = {"states": ("x",), "control_input": "u[1]", "disturbance_inputs": ()} | kwargs
    with pytest.raises(ValueError, match=pattern):
        FmuPlant(array_fmu, **args)
