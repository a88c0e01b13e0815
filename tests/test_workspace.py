"""The sampled workspace (poppy_ctrl.analysis): FK batch, sampling, volume estimate, inside/outside model."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from poppy_ctrl.analysis import (
    batch_fk,
    estimate_volume,
    optimized_bounds,
    reach_witness,
    sample_configurations,
    sample_workspace,
    volume_convergence,
)
from poppy_ctrl.exceptions import InvalidInput
from poppy_ctrl.kinematics.frames import paper_to_pelvis, pelvis_to_paper
from poppy_ctrl.kinematics.robot import RobotModel
from poppy_ctrl.model.params import HIP_YAW_LATERAL, SHIN_LENGTH, THIGH_LENGTH

LEG = THIGH_LENGTH + SHIN_LENGTH  # [m] hip pitch axis -> ankle, knee straight
REACH = HIP_YAW_LATERAL + LEG  # [m] no ankle point is farther than this from the pelvis centre
PAPER_TARGETS_CM = np.array([[17.0, -14.0, -27.0], [13.0, -11.0, -25.0]])  # Table 4, paper frame
HIP = np.array([0.0, HIP_YAW_LATERAL, 0.0])  # [m] left hip yaw/pitch centre at zero roll


@pytest.fixture(scope="module")
def leg(robot):
    return robot.chain("pelvis", "l_ankle")


@pytest.fixture(scope="module")
def ws(leg):
    return sample_workspace(leg, n=100_000, seed=1)


# ----------------------------------------------------------------------------- batch FK and sampling
@pytest.mark.parametrize(
    ("floating", "base", "tip"),
    [
        (False, "pelvis", "l_ankle"),
        (False, "pelvis", "r_sole"),
        (True, "l_thigh", "l_sole"),
        (True, "pelvis", "l_ankle"),
    ],
)
def test_batch_fk_matches_chain_fk(floating, base, tip, rng):
    robot = RobotModel.default(floating=floating)
    q_ref = robot.neutral()
    if floating:  # a rotated, shifted root and bent hips: the prefix before the chain must be handled
        q_ref[:3] = [0.1, -0.2, 0.3]
        q_ref[3:7] = np.array([0.2, -0.1, 0.3, 0.9]) / np.linalg.norm([0.2, -0.1, 0.3, 0.9])
        for name, v in (("l_hip_x", 0.2), ("l_hip_z", -0.3), ("l_hip_y", 0.4)):
            q_ref[robot.model.joints[robot.model.getJointId(name)].idx_q] = v
    chain = robot.chain(base, tip, q_ref=q_ref)
    qs = chain.random_q(rng, 300)
    expected = np.array([chain.fk(q) for q in qs])
    got = batch_fk(chain, qs)
    assert np.max(np.abs(got - expected)) < 1e-12, f"batched FK disagrees with Chain.fk for {base}->{tip}"


def test_samples_are_in_limits_and_deterministic(leg):
    for f in (0.0, 0.2):
        q = sample_configurations(leg, 5000, seed=3, limit_fraction=f)
        assert q.shape == (5000, leg.n)
        assert np.all(q >= leg.lower - 1e-9) and np.all(q <= leg.upper + 1e-9), "a sample left the joint limits"
        assert np.array_equal(q, sample_configurations(leg, 5000, seed=3, limit_fraction=f)), "same seed, other draw"
        assert np.array_equal(q[:100], sample_configurations(leg, 100, seed=3, limit_fraction=f)), (
            "the first m rows must be the m-sample draw (prefixes are used for the convergence study)"
        )
    at_limit = np.isclose(sample_configurations(leg, 5000, seed=3, limit_fraction=0.2), leg.lower) | np.isclose(
        sample_configurations(leg, 5000, seed=3, limit_fraction=0.2), leg.upper
    )
    assert 0.3 < at_limit.mean() < 0.5, (
        f"limit_fraction 0.2 should put ~40% of values at a limit, got {at_limit.mean()}"
    )
    assert not np.array_equal(sample_configurations(leg, 100, seed=3), sample_configurations(leg, 100, seed=4))


def test_workspace_is_deterministic(leg):
    a = sample_workspace(leg, n=20_000, seed=7)
    b = sample_workspace(leg, n=20_000, seed=7)
    assert np.array_equal(a.points, b.points) and a.volume == b.volume, "same seed must give the same workspace"
    c = sample_workspace(leg, n=20_000, seed=8)
    assert not np.array_equal(a.points, c.points)


def test_points_are_fk_of_configurations(ws, leg):
    for i in (0, 17, 99_999):
        assert np.allclose(ws.points[i], leg.fk(ws.configurations[i]), atol=1e-12)
    assert np.all(ws.bounds[0] <= ws.points.min(axis=0)) and np.all(ws.bounds[1] >= ws.points.max(axis=0))


# ----------------------------------------------------------------------------- inside / outside
def test_fresh_fk_points_are_inside(ws, leg):
    for f in (0.0, 0.3):  # plain uniform and heavily limit-weighted draws, another seed than the workspace's
        qs = sample_configurations(leg, 20_000, seed=12345, limit_fraction=f)
        inside = ws.contains(batch_fk(leg, qs))
        assert inside.all(), f"limit_fraction {f}: {(~inside).sum()} of 20000 reachable points classified outside"


@given(st.lists(st.floats(0.0, 1.0), min_size=5, max_size=5))
def test_any_in_limit_configuration_is_inside(ws, leg, u):
    q = leg.lower + np.array(u) * (leg.upper - leg.lower)  # includes configurations exactly at the limits
    assert ws.contains(leg.fk(q))[0], f"reachable point of q={np.degrees(q).round(2)} deg classified outside"


def test_samples_are_inside(ws):
    assert ws.contains(ws.points[::7]).all(), "every sample lies within the margin of itself"


@given(st.floats(-1.0, 1.0), st.floats(-1.0, 1.0), st.floats(-1.0, 1.0), st.floats(REACH + 0.07, 3.0))
def test_points_beyond_the_leg_are_outside(ws, x, y, z, r):
    d = np.array([x, y, z])
    if np.linalg.norm(d) < 1e-3:
        d = np.array([0.0, 0.0, -1.0])
    p = r * d / np.linalg.norm(d)
    # (k + 1) h sqrt(3) = 2 * 0.02 * 1.73 < 0.07: the classification guarantee puts p outside
    assert not ws.contains(p)[0], f"{p} is {np.linalg.norm(p):.3f} m from the pelvis, beyond the reach {REACH:.3f} m"


def test_hip_centre_and_far_points_are_outside(ws):
    # Knee flexion <= 112 deg keeps the ankle >= 0.200 m from the hip centre, which roll moves < 0.04 m.
    far = np.array([HIP, [1.0, 1.0, 1.0], [0.0, HIP_YAW_LATERAL, -(LEG + 0.1)], [0.0, 1.0, 0.0]])
    inside, dist = ws.contains(far, return_distance=True)
    assert not inside.any(), f"points {far[inside].tolist()} wrongly classified inside"
    assert np.all(dist > 0.09), f"nearest-sample distances {dist} should be large for these points"


@given(st.floats(-0.6, 0.6), st.floats(-0.6, 0.6), st.floats(-0.6, 0.6))
def test_contains_respects_its_documented_margin(ws, x, y, z):
    p = np.array([x, y, z])
    inside, dist = ws.contains(p, return_distance=True)
    k, h = ws.margin_voxels, ws.voxel_size
    if inside[0]:
        assert dist[0] <= (k + 1) * h * math.sqrt(3) + 1e-12, f"{p} inside but {dist[0]:.4f} m from every sample"
    if dist[0] <= k * h:  # Euclidean <= k h implies Chebyshev <= k h
        assert inside[0], f"{p} is {dist[0]:.4f} m from a sample (<= k h) but classified outside"


def test_paper_targets_are_inside_with_witnesses(ws, leg):
    targets = paper_to_pelvis(PAPER_TARGETS_CM)
    inside, dist = ws.contains(targets, return_distance=True)
    assert np.all(dist < 0.02), f"samples should pass within 2 cm of the paper's targets, nearest {dist} m"
    assert inside.all(), f"the paper's Table 4 targets {PAPER_TARGETS_CM.tolist()} cm must be reachable"
    for w in reach_witness(ws, targets):
        assert w.reached and w.error_m < 1e-6, f"no in-limit configuration reaches {w.target} (error {w.error_m})"
        assert leg.within_limits(w.q, 1e-9), "the witness configuration leaves the joint limits"
        assert np.allclose(leg.fk(w.q), w.target, atol=1e-6)
    (hip,) = reach_witness(ws, HIP)
    assert not hip.reached and hip.error_m > 0.1, "the hip centre is unreachable (minimum leg length 0.2 m)"


def test_optimized_bounds_contain_sample_bounds_and_are_reached(ws, leg):
    b = optimized_bounds(ws)
    assert np.all(b.lower <= ws.bounds[0] + 1e-12) and np.all(b.upper >= ws.bounds[1] - 1e-12)
    for a in range(3):
        for q, v in ((b.q_lower[a], b.lower[a]), (b.q_upper[a], b.upper[a])):
            assert leg.within_limits(q, 1e-9), "a bound's witness leaves the joint limits"
            assert abs(leg.fk(q)[a] - v) < 1e-12, "a bound must be reached by its witness configuration"
    assert np.all(np.linalg.norm(np.vstack((b.lower, b.upper)), axis=1) <= 3 * REACH)
    # Straight leg swung backward (hip pitch up to +100 deg) reaches x = -LEG exactly.
    assert b.lower[0] == pytest.approx(-LEG, abs=1e-6), f"min x {b.lower[0]} should be -{LEG} (leg straight back)"


def test_right_leg_mirrors_left_in_the_paper_frame(robot, ws):
    left = optimized_bounds(ws)
    right_ws = sample_workspace(robot.chain("pelvis", "r_ankle"), n=100_000, seed=1)
    right = optimized_bounds(right_ws)
    lp = pelvis_to_paper(np.vstack((left.lower, left.upper)), "left")
    rp = pelvis_to_paper(np.vstack((right.lower, right.upper)), "right")
    assert np.allclose(np.sort(lp, axis=0), np.sort(rp, axis=0), atol=1e-3), (
        "the right leg's workspace in its mirrored paper frame must equal the left one's (cm)"
    )
    assert right_ws.to_paper().side == "right" and ws.to_paper().side == "left"


def test_to_paper(ws):
    view = ws.to_paper()
    assert np.allclose(view.points_cm, pelvis_to_paper(ws.points))
    assert np.allclose(view.bounds_cm[0], view.points_cm.min(axis=0))
    assert np.allclose(view.bounds_cm[1], view.points_cm.max(axis=0))
    assert view.volume_cm3 == pytest.approx(ws.volume.volume * 1e6)


# ----------------------------------------------------------------------------- volume
def test_volume_is_positive_and_below_the_sphere_bound(ws):
    sphere = 4 / 3 * math.pi * LEG**3  # the ankle stays within LEG of the (moving) hip: a generous bound
    v = ws.volume
    assert 0 < v.inner <= v.volume <= v.outer, f"bracket out of order: {v}"
    assert v.volume < sphere, f"volume {v.volume} m^3 above the sphere bound {sphere} m^3"
    assert v.volume < ws.convex_hull_volume(), "the hollow, non-convex set must be smaller than its hull"


def test_volume_is_stable_between_resolutions(leg):
    # The documented regime: limit_fraction 0.1, 1.6e6 samples, h = 2 and 1.4 cm agree within 5 %.
    q = sample_configurations(leg, 1_600_000, seed=0, limit_fraction=0.1)
    pts = batch_fk(leg, q)
    rows = volume_convergence(pts, [0.02, 0.014], [400_000, 1_600_000])
    (h2_q, h2), (h1_q, h1) = rows[:2], rows[2:]
    for quarter, full in ((h2_q, h2), (h1_q, h1)):
        change = abs(full.volume - quarter.volume) / full.volume
        assert change < 0.05, f"h={full.voxel_size}: estimate moved {change:.1%} from n/4 to n samples"
    assert abs(h2.volume - h1.volume) / h1.volume < 0.05, f"estimates {h2.volume}, {h1.volume} m^3 differ > 5%"


def test_estimator_on_a_ball_of_known_volume():
    rng = np.random.default_rng(0)
    n, radius = 1_000_000, 0.3
    d = rng.normal(size=(n, 3))
    pts = d / np.linalg.norm(d, axis=1)[:, None] * (radius * rng.random(n) ** (1 / 3))[:, None]
    true = 4 / 3 * math.pi * radius**3
    for h in (0.04, 0.02):
        est = estimate_volume(pts, h)
        assert est.inner < true < est.outer, f"h={h}: true volume outside the bracket [{est.inner}, {est.outer}]"
        assert abs(est.volume - true) / true < 0.05, f"h={h}: estimate {est.volume} vs true {true} m^3"


# ----------------------------------------------------------------------------- bad inputs
@pytest.mark.parametrize(
    "targets",
    [[np.nan, 0.0, 0.0], [[0.1, 0.2, np.inf]], [0.1, 0.2], np.zeros((4, 2)), np.zeros((0, 3)), "abc", [["a", 1, 2]]],
)
def test_bad_targets_raise(ws, targets):
    with pytest.raises(InvalidInput):
        ws.contains(targets)
    with pytest.raises(InvalidInput):
        ws.nearest(targets)


@pytest.mark.parametrize(
    ("kwargs", "named"),
    [
        ({"n": 0}, "sample count n = 0"),
        ({"n": -5}, "sample count n = -5"),
        ({"n": 2.5}, "sample count n = 2.5"),
        ({"n": True}, "sample count n = True"),
        ({"n": "100"}, "sample count n = '100'"),
        ({"voxel_size": 0.0}, "voxel size 0.0"),
        ({"voxel_size": -0.01}, "voxel size -0.01"),
        ({"voxel_size": float("nan")}, "voxel size nan"),
        ({"voxel_size": "fine"}, "voxel size 'fine'"),
        ({"voxel_size": 1e-4}, "use a voxel size >="),  # grid too large: refused with the smallest usable size
        ({"margin_voxels": -1}, "margin_voxels = -1"),
        ({"margin_voxels": 1.5}, "margin_voxels = 1.5"),
        ({"limit_fraction": 0.7}, "limit_fraction = 0.7"),
        ({"limit_fraction": -0.1}, "limit_fraction = -0.1"),
        ({"seed": -1}, "seed = -1"),
        ({"seed": "abc"}, "seed = 'abc'"),
        ({"chain": "pelvis->l_ankle"}, "not str"),
    ],
)
def test_bad_sampling_arguments_raise(leg, kwargs, named):
    with pytest.raises(InvalidInput) as err:
        sample_workspace(**{"chain": leg, "n": 1000, **kwargs})
    assert named in str(err.value), f"the message should name the bad value ({named!r}): {err.value}"


def test_bad_convergence_and_fk_arguments_raise(ws, leg):
    with pytest.raises(InvalidInput, match="exceed"):
        volume_convergence(ws.points[:10], [0.02], [11])
    with pytest.raises(InvalidInput):
        volume_convergence(ws.points, [], [10])
    with pytest.raises(InvalidInput):
        volume_convergence(ws.points, [0.0], [10])
    with pytest.raises(InvalidInput):
        batch_fk(leg, np.zeros((3, 4)))
    with pytest.raises(InvalidInput):
        batch_fk(leg, np.full((3, 5), np.nan))
    with pytest.raises(InvalidInput):
        reach_witness(ws, [0.1, 0.1, 0.1], starts=0)
    with pytest.raises(InvalidInput):
        optimized_bounds(ws, starts=0)


def test_with_voxels_equals_sampling_at_that_voxel_size(leg):
    coarse = sample_workspace(leg, n=50_000, seed=5, voxel_size=0.04)
    direct = sample_workspace(leg, n=50_000, seed=5, voxel_size=0.02, margin_voxels=2)
    rebinned = coarse.with_voxels(0.02, margin_voxels=2)
    assert rebinned.volume == direct.volume and rebinned.volume_check == direct.volume_check
    probe = sample_configurations(leg, 2000, seed=6, limit_fraction=0.0)
    near = batch_fk(leg, probe)
    far = near * 1.6  # mostly outside: the probe must see both answers
    probe_pts = np.vstack((near, far))
    assert np.array_equal(rebinned.contains(probe_pts), direct.contains(probe_pts))
    assert direct.contains(near).all() and not direct.contains(far).all(), "the probe must hit both answers"
    with pytest.raises(InvalidInput):
        coarse.with_voxels(-1.0)


def test_witnesses_for_many_fk_targets(ws, leg):
    """reach_witness answers FK targets through the IK's batch solve: every one reached, in limits."""
    targets = np.array([leg.fk(q) for q in leg.random_q(np.random.default_rng(44), 200)])
    for w in reach_witness(ws, targets):
        assert w.reached and w.error_m <= 1e-6 and leg.within_limits(w.q, 1e-9)
        assert np.linalg.norm(leg.fk(w.q) - w.target) <= 1e-6
