"""Joint limits checked against the URDF text itself, read here with ElementTree (not Pinocchio, not the code).

Tests elsewhere compare iterates with ``chain.lower``/``chain.upper``; if the code widened those, they would not
notice. Here the limits come from the description's ``<limit>`` elements, and every solver's iterates on targets
that press against the limits are checked against them with this file's own tolerance.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from poppy_ctrl.ik import make_solver
from poppy_ctrl.kinematics.robot import RobotModel

LIMIT_TOL = 1e-9  # [rad] this test's own slack
DATA = Path(__file__).parent / "data"


def xml_limits(urdf_text: str) -> dict[str, tuple[float, float]]:
    root = ET.fromstring(urdf_text)
    out = {}
    for j in root.iter("joint"):
        lim = j.find("limit")
        if j.get("type") in ("revolute", "prismatic") and lim is not None:
            out[j.get("name")] = (float(lim.get("lower")), float(lim.get("upper")))
    return out


CHAINS = [
    (None, "pelvis", "l_ankle"),
    (None, "pelvis", "r_sole"),
    (DATA / "leg6_roll.urdf", "torso", "sole"),
    (DATA / "quad_leg3.urdf", "body", "fl_foot"),
]


def _chain(path, base, tip):
    robot = RobotModel.default() if path is None else RobotModel.from_urdf(path)
    return robot.chain(base, tip)


@pytest.mark.parametrize(("path", "base", "tip"), CHAINS)
def test_chain_limits_are_the_urdf_limits(path, base, tip):
    chain = _chain(path, base, tip)
    limits = xml_limits(chain.robot.urdf_text)
    for name, lo, hi in zip(chain.joint_names, chain.lower, chain.upper):
        assert (lo, hi) == limits[name], f"joint {name}: chain limits [{lo}, {hi}] differ from the URDF's"


@pytest.mark.parametrize("solver", ["qp", "placo", "ccd", "jacobian"])
@pytest.mark.parametrize(("path", "base", "tip"), CHAINS[:1] + CHAINS[2:])
def test_iterates_stay_inside_the_urdf_limits_on_targets_beyond_them(solver, path, base, tip):
    chain = _chain(path, base, tip)
    limits = xml_limits(chain.robot.urdf_text)
    lo = np.array([limits[n][0] for n in chain.joint_names])
    hi = np.array([limits[n][1] for n in chain.joint_names])
    rng = np.random.default_rng(3)
    # Targets the leg could reach only with every joint pushed 0.3 rad past a limit: solvers press the limits.
    targets = [chain.fk(np.where(rng.random(chain.n) < 0.5, lo - 0.3, hi + 0.3)) for _ in range(4)]
    ik = make_solver(solver, chain, max_iter=300)
    for t in targets:
        r = ik.solve(t)
        excess = max(float(np.max(lo - r.q_path)), float(np.max(r.q_path - hi)))
        assert excess <= LIMIT_TOL, f"{solver}: an iterate leaves the URDF's limits by {excess:.3g} rad"
