"""Far targets return at once with every solver, and degenerate descriptions are refused at load.

A finite target however far (100 m, 1e20 m) gives ``converged=False``, the honest distance and no exception,
in about the iterations of an ordinary unreachable target. A joint with a zero axis is refused when the URDF
is loaded; a continuous joint is refused by name when a chain includes it.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from poppy_ctrl.exceptions import InvalidInput, ModelLoadError
from poppy_ctrl.ik import make_solver
from poppy_ctrl.kinematics.robot import RobotModel

DATA = Path(__file__).parent / "data"
SOLVERS = ["qp", "placo", "ccd", "jacobian"]
LIMIT_TOL = 1e-9  # [rad]
REL_TOL = 1e-12  # relative agreement of the reported distance with this test's own


def _chains():
    return {
        "poppy": RobotModel.default().chain("pelvis", "l_ankle"),
        "leg6": RobotModel.from_urdf(DATA / "leg6_roll.urdf").chain("torso", "sole"),
    }


@pytest.mark.parametrize("leg", ["poppy", "leg6"])
@pytest.mark.parametrize("solver", SOLVERS)
def test_far_targets_return_unconverged_with_the_honest_distance(solver, leg):
    chain = _chains()[leg]
    ik = make_solver(solver, chain, max_iter=500)
    ordinary = ik.solve(chain.fk(chain.neutral()) + np.array([0.0, 0.0, -1.0]))  # 1 m past the stretched leg
    assert not ordinary.converged
    for d in (100.0, 1e6, 1e20, 1e100):
        target = np.array([0.6, -0.3, -0.74]) * d
        r = ik.solve(target)
        tip = chain.fk(r.q)
        honest = math.hypot(*(tip - target).tolist())
        assert not r.converged and math.isfinite(r.error_m), f"{solver} at {d:g} m: {r.error_m}"
        assert abs(r.error_m - honest) <= REL_TOL * honest, f"{solver}: error_m {r.error_m} is not |tip - target|"
        assert r.iterations <= 2 * ordinary.iterations + 2, (
            f"{solver} at {d:g} m: {r.iterations} iterations, an ordinary unreachable target takes "
            f"{ordinary.iterations}"
        )
        assert np.all(r.q_path >= chain.lower - LIMIT_TOL) and np.all(r.q_path <= chain.upper + LIMIT_TOL)

        # The result is the best configuration visited for the real target: |p - t|^2 - |t|^2 = |p|^2 - 2 p.t
        # ranks the visited tips without the round-off of |p - t| for a huge |t|.
        def key(p, target=target):
            return np.einsum("ij,ij->i", p, p) - 2.0 * p @ target

        best = key(r.tip_path).min()
        assert key(tip[None])[0] <= best + 1e-9 * abs(best), f"{solver}: a visited tip was closer to the target"


def test_absurd_targets_are_refused_with_the_allowed_range(left_leg):
    ik = make_solver("qp", left_leg)
    for bad in ([1e101, 0, 0], [0, -1e200, 0], [0, 0, 1e308]):
        with pytest.raises(InvalidInput, match=r"out of range; each coordinate must be in \[-1e\+100, 1e\+100\] m"):
            ik.solve(bad)
    with pytest.raises(InvalidInput, match=r"allowed: \[1, 1000000\]"):
        make_solver("ccd", left_leg, max_iter=10**9)


def _quad_text(old: str, new: str) -> str:
    text = (DATA / "quad_leg3.urdf").read_text()
    assert old in text
    return text.replace(old, new, 1)


def test_zero_axis_is_refused_at_load_naming_the_joint_and_line():
    text = _quad_text('<axis xyz="0 1 0"/>', '<axis xyz="0 0 0"/>')
    line = text[: text.index('<axis xyz="0 0 0"/>')].count("\n") + 1
    with pytest.raises(ModelLoadError, match=rf'line {line}: joint "fl_hip_flex" has a zero axis'):
        RobotModel.from_string(text, source="quad")
    with pytest.raises(ModelLoadError, match=r'axis xyz="0 1 nan": expected 3 finite numbers'):
        RobotModel.from_string(_quad_text('<axis xyz="0 1 0"/>', '<axis xyz="0 1 nan"/>'))


def test_continuous_joint_is_refused_saying_so():
    robot = RobotModel.from_string(_quad_text('name="fl_knee" type="revolute"', 'name="fl_knee" type="continuous"'))
    robot.chain("body", "fl_upper")  # a chain without the continuous joint is fine
    msg = r'joint "fl_knee" is continuous: continuous joints \(1-DOF revolute joints without limits\) are not supported'
    with pytest.raises(ModelLoadError, match=msg):
        robot.chain("body", "fl_foot")
    with pytest.raises(ModelLoadError, match=msg):
        make_solver("placo", robot.chain("body", "fl_upper"))
