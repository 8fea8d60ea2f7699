"""FmuPlant: names, causality checks, reset without re-extraction, get/set, cleanup."""

import math
import os
import re
import zipfile

import pytest

from cosim import FmuError, FmuPlant


def test_defaults_fit_the_cartpole_fmu(cartpole_fmu):
    with FmuPlant(cartpole_fmu) as plant:
        assert plant.fmi_version.startswith("2.")
        assert plant.state_names == ("x", "v", "theta", "omega")
        assert plant.input_names == ("F",)
        assert plant.disturbance_names == ("F_dist", "tau_dist")
        assert plant.output_names == plant.state_names
        assert len(plant.sha256) == 64
        plant.reset(x0=[0.1, 0.2, 0.3, 0.4])
        assert plant.states() == [0.1, 0.2, 0.3, 0.4]
        assert plant.parameters["M"] == 1.0 and plant.parameters["g"] == 9.81


@pytest.mark.parametrize(
    "kwargs, pattern",
    [
        ({"states": ("x", "v", "psi", "omega")}, r"CartPole.fmu: no variable named 'psi' \(argument states\)"),
        ({"control_input": "theta"}, r"'theta' \(argument control_input\) has causality 'output', expected 'input'"),
        ({"disturbance_inputs": ("F_dist", "M")}, r"'M' \(argument disturbance_inputs\) has causality 'parameter'"),
        ({"outputs": ("x", "nope")}, r"no variable named 'nope' \(argument outputs\)"),
        ({"parameters": {"theta": 1.0}}, r"'theta' \(argument parameters\) has causality 'output', expected 'parameter'"),
        ({"parameters": {"mass": 1.0}}, r"no variable named 'mass' \(argument parameters\)"),
        ({"control_input": "F", "disturbance_inputs": ("F", "tau_dist")}, r"both as control_input and disturbance_inputs"),
        ({"states": ("x", "x")}, r"states repeats a name"),
    ],
)
def test_errors_name_the_fmu_and_the_variable(cartpole_fmu, kwargs, pattern):
    with pytest.raises(ValueError, match=pattern):
        FmuPlant(cartpole_fmu, **kwargs)


def test_model_exchange_only_fmu_is_rejected(cartpole_fmu, tmp_path):
    """Remove the <CoSimulation> element: FmuPlant must refuse with a clear message."""
    target = tmp_path / "MEonly.fmu"
    with zipfile.ZipFile(cartpole_fmu) as src, zipfile.ZipFile(target, "w") as dst:
        for item in src.infolist():
            data = src.read(item.filename)
            if item.filename == "modelDescription.xml":
                text = re.sub(r"<CoSimulation\b.*?</CoSimulation>|<CoSimulation\b[^>]*/>", "", data.decode(), flags=re.S)
                assert "<CoSimulation" not in text
                data = text.encode()
            dst.writestr(item, data)
    with pytest.raises(ValueError, match=r"MEonly.fmu: the FMU does not support Co-Simulation"):
        FmuPlant(target)
    with pytest.raises(ValueError, match="no FMU file"):
        FmuPlant(tmp_path / "missing.fmu")


def test_reset_reuses_extraction_and_restores_the_start(cartpole_fmu):
    """Two runs on one instance give identical results; parameters of one run do not leak."""
    plant = FmuPlant(cartpole_fmu)
    try:
        def run(params=None):
            plant.reset(x0=[0.0, 0.0, 0.1, 0.0], parameters=params)
            plant.set("F", 1.0)
            for k in range(100):
                plant.do_step(k * 0.01, 0.01)
            return plant.states()

        first = run()
        unzipdir = plant._unzipdir
        assert os.path.isdir(unzipdir)
        heavy = run({"M": 5.0})
        assert plant.parameters["M"] == 5.0
        again = run()
        assert plant._unzipdir == unzipdir  # no re-extraction
        assert plant.parameters["M"] == 1.0
        assert again == first
        assert heavy != first
    finally:
        plant.close()
    assert not os.path.exists(unzipdir)


def test_get_and_set_by_name_drive_the_fmu(cartpole_fmu):
    """Pushing the cart at rest toward +x moves it to +x and tips the pole toward -x."""
    with FmuPlant(cartpole_fmu) as plant:
        plant.reset(x0=[0.0, 0.0, 0.0, 0.0])
        plant.set_many({"F": 2.2, "F_dist": 0.0})
        assert plant.get("F") == 2.2
        for k in range(100):
            plant.do_step(k * 0.01, 0.01)
        x, v, theta, omega = plant.states()
        assert x > 0 and v > 0 and theta < 0 and omega < 0
        with pytest.raises(ValueError, match=r"cannot set 'theta' during a run"):
            plant.set("theta", 0.0)
        with pytest.raises(ValueError, match="no variable named 'nope'"):
            plant.get("nope")


def test_linear_momentum_without_gravity_and_friction(cartpole_fmu):
    """With g = 0 and no friction, F acts on the total mass: (M + m) x_cm'' = F, where the
    centre of mass x_cm = (M x + m (x + l sin theta)) / (M + m). An independent check of
    set-by-name, parameters and stepping."""
    M, m, l, F, T = 1.3, 0.2, 0.6, 1.5, 1.0
    with FmuPlant(cartpole_fmu, parameters={"M": M, "m": m, "l": l, "g": 0.0}) as plant:
        plant.reset(x0=[0.0, 0.0, 0.3, 0.0])
        plant.set("F", F)
        for k in range(100):
            plant.do_step(k * 0.01, 0.01)
        x, v, theta, omega = plant.states()
        x_cm = (M * x + m * (x + l * math.sin(theta))) / (M + m)
        x_cm0 = m * l * math.sin(0.3) / (M + m)
        assert x_cm - x_cm0 == pytest.approx(F * T**2 / (2 * (M + m)), rel=1e-9)


def test_fmu_error_is_raised_as_fmu_error_with_the_log(cartpole_fmu):
    with FmuPlant(cartpole_fmu) as plant:
        with pytest.raises(FmuError, match="CartPole.fmu: initialization failed"):
            plant.reset(parameters={"M": -1.0})
        plant.reset()  # the instance is usable again after a refused start
        with pytest.raises(FmuError, match="doStep"):
            plant.do_step(5.0, 0.01)  # not the FMU's current time


def test_x0_size_is_checked(cartpole_fmu):
    with FmuPlant(cartpole_fmu) as plant:
        with pytest.raises(ValueError, match="x0 has 3 values, expected 4"):
            plant.reset(x0=[0.0, 0.0, 0.0])


def test_rod_fmu_with_its_own_names(rod_fmu):
    names = dict(states=("s", "s_dot", "phi", "phi_dot"), control_input="u", disturbance_inputs=("u_dist",))
    with FmuPlant(rod_fmu, **names, parameters={"rod_length": 0.8}) as plant:
        plant.reset(x0=[0.0, 0.0, 0.05, 0.0])
        for k in range(10):
            plant.do_step(k * 0.01, 0.01)
        s, s_dot, phi, phi_dot = plant.states()
        assert phi > 0.05 and phi_dot > 0  # the rod falls away from upright
        assert plant.parameters["rod_length"] == 0.8
    with pytest.raises(ValueError, match="RodCart.fmu: no variable named 'F'"):
        FmuPlant(rod_fmu, states=names["states"])


def test_fmi3_fmu_is_driven_through_fmi3(cartpole_fmi3_fmu):
    with FmuPlant(cartpole_fmi3_fmu) as plant:
        assert plant.fmi_version.startswith("3.")
        plant.reset(x0=[0.0, 0.0, 0.1, 0.0])
        plant.set("F", 1.0)
        plant.do_step(0.0, 0.01)
        assert plant.get("F") == 1.0
        assert plant.states()[2] != 0.1


def _extract_in_worker(fmu_path: str) -> str:
    """In a pool worker: keep an FmuPlant alive until the worker exits, as a batch runner does."""
    global _KEPT
    _KEPT = FmuPlant(fmu_path)
    _KEPT.reset()
    return _KEPT._unzipdir


def test_extracted_files_are_removed_when_a_pool_worker_exits(cartpole_fmu):
    """Pool workers end with os._exit (no atexit); the extraction must still be deleted."""
    import concurrent.futures as cf
    import multiprocessing as mp

    with cf.ProcessPoolExecutor(max_workers=1, mp_context=mp.get_context("forkserver")) as pool:
        unzipdir = pool.submit(_extract_in_worker, str(cartpole_fmu)).result()
        assert os.path.isdir(unzipdir)
    assert not os.path.exists(unzipdir)
