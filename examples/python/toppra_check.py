# The independent check of panto-path's TOPP-RA: the same constraints (dumped by
# `PANTO_TOPP_DUMP=FILE cargo test -p panto-path dump -- --ignored`) solved by the toppra
# package (pip install toppra==0.6.10); prints both durations and their ratio.
import json, sys, numpy as np, toppra, toppra.algorithm as algo
from toppra.constraint import LinearConstraint, DiscretizationType
d = json.load(open(sys.argv[1]))
s = np.array(d["s"]); m = d["per_point"]; rows = np.array(d["rows"]).reshape(len(s), m, 3); xmax = np.array(d["x_max"])
class Mine(LinearConstraint):
    def __init__(self):
        super().__init__(); self.identical = True; self.discretization_type = DiscretizationType.Collocation
    def compute_constraint_params(self, path, gridpoints, *a, **k):
        assert np.allclose(gridpoints, s)
        F = np.eye(m); g = np.zeros(m)
        xb = np.stack([np.zeros(len(s)), xmax], axis=1)
        return rows[:, :, 0], rows[:, :, 1], -rows[:, :, 2], F, g, None, xb
path = toppra.SplineInterpolator(s, np.array(d["points"]))
inst = algo.TOPPRA([Mine()], path, gridpoints=s, solver_wrapper="seidel")
traj = inst.compute_trajectory(0, 0)
print(f"toppra {traj.duration:.6f} s, panto-path {d['duration_s']:.6f} s, ratio {d['duration_s']/traj.duration:.6f}, gridpoints {len(s)}")
