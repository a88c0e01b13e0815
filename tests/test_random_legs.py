"""Our QP IK, compiled and general, on legs generated at random (seeded): link lengths, joint axis directions,
origin offsets and rotations, joint limits, 3 to 7 joints, some prismatic. On FK-generated (reachable) targets
each path must reach >= 99.9 % at 1e-5 m, with every iterate inside the limits; the batch solve must give what
the serial one gives."""

from __future__ import annotations

import numpy as np
import pytest

from poppy_ctrl.ik import make_solver
from poppy_ctrl.kinematics.robot import RobotModel

SUCCESS_TOL = 1e-5  # [m]
MIN_SUCCESS = 0.999  # of all the targets over all the legs of one solver path
LIMIT_TOL = 1e-9  # [rad] or [m]
N_LEGS = 12
N_TARGETS = 150  # per leg


def random_leg_urdf(rng: np.random.Generator) -> str:
    """A serial leg ``base`` -> ``foot`` with random geometry and limits (URDF text)."""
    n = int(rng.integers(3, 8))
    prismatic = set(rng.choice(n, size=int(rng.random() < 0.3), replace=False).tolist())
    links = ['<link name="base"><inertial><mass value="1"/><inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" '
             'iyz="0" izz="0.01"/></inertial></link>']  # fmt: skip
    joints = []
    parent = "base"
    for k in range(n):
        child = f"l{k}"
        links.append(f'<link name="{child}"><inertial><mass value="0.3"/><inertia ixx="0.001" ixy="0" ixz="0" '
                     'iyy="0.001" iyz="0" izz="0.001"/></inertial></link>')  # fmt: skip
        length = rng.uniform(0.0, 0.3) if k else rng.uniform(0.0, 0.08)
        direction = rng.normal(size=3)
        offset = length * direction / np.linalg.norm(direction)
        rpy = rng.uniform(-np.pi, np.pi, 3) * (rng.random() < 0.6)
        if rng.random() < 0.5:  # an axis along x, y or z, else any direction
            axis = np.eye(3)[rng.integers(3)] * rng.choice([-1.0, 1.0])
        else:
            axis = rng.normal(size=3)
            axis /= np.linalg.norm(axis)
        if k in prismatic:
            kind, lo = "prismatic", -rng.uniform(0.0, 0.1)
            hi = lo + rng.uniform(0.02, 0.2)
        else:
            kind, lo = "revolute", -rng.uniform(0.1, 3.0)
            hi = rng.uniform(0.1, 3.0)
        joints.append(
            f'<joint name="j{k}" type="{kind}"><parent link="{parent}"/><child link="{child}"/>'
            f'<origin xyz="{" ".join(f"{v:.6f}" for v in offset)}" rpy="{" ".join(f"{v:.6f}" for v in rpy)}"/>'
            f'<axis xyz="{" ".join(f"{v:.6f}" for v in axis)}"/>'
            f'<limit lower="{lo:.6f}" upper="{hi:.6f}" effort="10" velocity="5"/></joint>'
        )
        parent = child
    foot = rng.normal(size=3)
    foot *= rng.uniform(0.02, 0.25) / np.linalg.norm(foot)
    links.append('<link name="foot"><inertial><mass value="0.1"/><inertia ixx="0.001" ixy="0" ixz="0" '
                 'iyy="0.001" iyz="0" izz="0.001"/></inertial></link>')  # fmt: skip
    joints.append(
        f'<joint name="foot_fixed" type="fixed"><parent link="{parent}"/><child link="foot"/>'
        f'<origin xyz="{" ".join(f"{v:.6f}" for v in foot)}" rpy="0 0 0"/></joint>'
    )
    return '<?xml version="1.0"?><robot name="random_leg">' + "".join(links + joints) + "</robot>"


def random_chains(seed: int, count: int):
    rng = np.random.default_rng(seed)
    return [RobotModel.from_string(random_leg_urdf(rng), f"random leg {k}").chain("base", "foot") for k in range(count)]


@pytest.fixture(scope="module")
def legs():
    return random_chains(20261219, N_LEGS)


def test_generator_covers_the_shapes(legs):
    sizes = {c.n for c in legs}
    assert len(sizes) >= 3, f"joint counts {sizes}: the legs should differ in size"
    assert any(not c.joint_axes(c.neutral())[2].all() for c in legs), "some leg has a prismatic joint"


@pytest.mark.parametrize("path", ["compiled", "general"])
def test_random_legs_reach_fk_targets(legs, path):
    reached = total = 0
    misses = []
    for k, chain in enumerate(legs):
        ik = make_solver("qp", chain, compiled=(path == "compiled"))
        assert (ik.compiled is not None) == (path == "compiled")
        rng = np.random.default_rng(k)
        for q in chain.random_q(rng, N_TARGETS):
            target = chain.fk(q)
            r = ik.solve(target)
            ok = np.linalg.norm(chain.fk(r.q) - target) <= SUCCESS_TOL
            reached += ok
            total += 1
            if not ok:
                misses.append((k, r.status, r.error_m))
            assert np.all(r.q_path >= chain.lower - LIMIT_TOL) and np.all(r.q_path <= chain.upper + LIMIT_TOL)
    assert reached >= MIN_SUCCESS * total, f"{path}: reached {reached} of {total}; misses {misses}"


def test_random_legs_batch_equals_serial(legs):
    for k, chain in enumerate(legs[:4]):
        ik = make_solver("qp", chain)
        targets = np.array([chain.fk(q) for q in chain.random_q(np.random.default_rng(100 + k), 60)])
        b = ik.solve_batch(targets)
        for i, t in enumerate(targets):
            r = ik.solve(t)
            assert np.array_equal(b.q[i], r.q) and b.converged[i] == r.converged, f"leg {k}, target {i}"
            assert b.iterations[i] == r.iterations and b.restarts[i] == r.restarts, f"leg {k}, target {i}"


def test_random_legs_batch_from_the_nearest_start(legs):
    """q0="nearest" (a table pose per target) on every random leg: >= 99.9 % at 1e-5 m by Pinocchio's FK, every
    result inside the limits, and each target what the serial solve gives from that start (on a few)."""
    reached = total = 0
    for k, chain in enumerate(legs):
        ik = make_solver("qp", chain)
        targets = np.array([chain.fk(q) for q in chain.random_q(np.random.default_rng(200 + k), N_TARGETS)])
        b = ik.solve_batch(targets, q0="nearest")
        err = np.linalg.norm(np.array([chain.fk(q) for q in b.q]) - targets, axis=1)
        reached += int(np.sum(err <= SUCCESS_TOL))
        total += len(targets)
        assert np.all(b.q >= chain.lower - LIMIT_TOL) and np.all(b.q <= chain.upper + LIMIT_TOL)
        q0 = ik.nearest_start(targets[:10])
        for i in range(10):
            assert np.array_equal(b.q[i], ik.solve(targets[i], q0[i]).q), f"leg {k}, target {i}"
    assert reached >= MIN_SUCCESS * total, f"reached {reached} of {total}"
