"""The FMI 2.0 FMUs load and simulate in fmpy (Co-Simulation and Model Exchange agree)."""

import fmpy
import numpy as np


def test_cartpole_cs_and_me_simulate(cartpole_fmu):
    start = {"theta": 0.1}
    cs = fmpy.simulate_fmu(str(cartpole_fmu), stop_time=1.0, output_interval=0.01, start_values=start)
    me = fmpy.simulate_fmu(str(cartpole_fmu), fmi_type="ModelExchange", solver="CVode", stop_time=1.0,
                           output_interval=0.01, start_values=start, relative_tolerance=1e-10)
    assert cs["theta"][-1] > 0.1  # falls away from upright
    np.testing.assert_allclose(cs["theta"], me["theta"], rtol=0, atol=1e-6)


def test_rod_simulates(rod_fmu):
    result = fmpy.simulate_fmu(str(rod_fmu), stop_time=0.5, start_values={"phi": 0.1})
    assert result["phi"][-1] > 0.1
