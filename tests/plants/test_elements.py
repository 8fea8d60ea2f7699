"""plants.elements on the FMI 3 array fixture: element names, row-major order, start values."""

from __future__ import annotations

import numpy as np
from fmpy import read_model_description

from plants.elements import ElementTable, element_names, shape, start_values


def test_names_and_start_values_are_row_major(array_fmu):
    md = read_model_description(str(array_fmu))
    var = {v.name: v for v in md.modelVariables}
    assert shape(var["B"]) == (3, 2) and shape(var["y"]) == ()
    assert element_names(var["y"]) == ["y"]
    assert element_names(var["B"]) == ["B[1,1]", "B[1,2]", "B[2,1]", "B[2,2]", "B[3,1]", "B[3,2]"]
    # the declared B = [[1, 0], [0, 2], [-1, 0.5]]: B[3,2] is the last value of the start attribute
    B = np.array(start_values(var["B"])).reshape(3, 2)
    assert B[2, 1] == float(var["B"].start.split()[-1]) == 0.5
    assert start_values(var["y"]) == [0.0]   # no start declared


def test_the_table_finds_elements_and_expands_arrays(array_fmu):
    table = ElementTable(read_model_description(str(array_fmu)).modelVariables)
    assert table["x[2]"].offset == 1 and table["x[2]"].variable.name == "x" and not table["x[2]"].is_scalar
    assert table["A[2,3]"].offset == 5 and table["y"].is_scalar
    assert "x[4]" not in table and "x[0]" not in table and "x" not in table
    assert table.expand(["y", "x", "u[2]", "nope"]) == ("y", "x[1]", "x[2]", "x[3]", "u[2]", "nope")
    assert table.names(lambda v: v.causality == "input") == ("u[1]", "u[2]")
