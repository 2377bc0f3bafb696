"""The independent check of panto-path's TOPP-RA: the same constraint rows, solved by the
toppra package (pip install toppra==0.6.10).

Input (a JSON file): the gridpoints `s`, `per_point` rows [a, b, c] per gridpoint (a·u + b·x <= c,
x = ṡ², u = s̈, collocated), the bound `x_max` at each gridpoint and the path's `points`. Prints
{"duration_s": ...}, toppra's time from rest to rest along the path.
"""
import json
import sys

import numpy as np
import toppra
import toppra.algorithm as algo
from toppra.constraint import DiscretizationType, LinearConstraint

toppra.setup_logging("WARNING")

d = json.load(open(sys.argv[1]))
s = np.array(d["s"])
m = d["per_point"]
rows = np.array(d["rows"]).reshape(len(s), m, 3)
x_max = np.array(d["x_max"])


class Rows(LinearConstraint):
    """a u + b x + c = v, v <= 0 with c = -rows' c; 0 <= x <= x_max."""

    def __init__(self):
        super().__init__()
        self.identical = True
        self.discretization_type = DiscretizationType.Collocation

    def compute_constraint_params(self, path, gridpoints, *args, **kwargs):
        assert np.allclose(gridpoints, s)
        xbound = np.stack([np.zeros(len(s)), x_max], axis=1)
        return rows[:, :, 0], rows[:, :, 1], -rows[:, :, 2], np.eye(m), np.zeros(m), None, xbound


path = toppra.SplineInterpolator(s, np.array(d["points"]))
instance = algo.TOPPRA([Rows()], path, gridpoints=s, solver_wrapper="seidel")
trajectory = instance.compute_trajectory(0, 0)
if trajectory is None:
    sys.exit("toppra found no parameterisation")
print(json.dumps({"duration_s": trajectory.duration}))
