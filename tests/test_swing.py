"""Swing-foot trajectory optimisation: requirements checked independently with Pinocchio on fine samples.

The checks here recompute everything from the returned trajectory (``chain.placement`` at 2 kHz), so
they do not trust the planner's own validation report; the report is tested separately against
requests it must reject.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from poppy_ctrl.exceptions import InvalidInput, TrajectoryInfeasible, UnknownName
from poppy_ctrl.io import read_csv_columns
from poppy_ctrl.robot_io.pypot_move import LEG_JOINTS, MAX_GAP_S
from poppy_ctrl.scenarios.swing_grid import GridFileError, load_grid
from poppy_ctrl.trajopt import Obstacle, SwingPlanner, SwingRequest, default_stance_sole, validate
from poppy_ctrl.trajopt.pypot_move import swing_move, write_pypot_move
from poppy_ctrl.trajopt.request import SOLE_HALF_LENGTH, SOLE_HALF_WIDTH
from poppy_ctrl.trajopt.transcription import SwingNLP

RATE = 2000.0  # [Hz] independent check rate (twice the planner's validation rate)
LIMIT_TOL = 1e-9  # [rad]
CORNERS = np.array([[sx * SOLE_HALF_LENGTH, sy * SOLE_HALF_WIDTH, 0.0] for sx in (1, -1) for sy in (1, -1)])


@pytest.fixture(scope="module")
def planner() -> SwingPlanner:
    return SwingPlanner()


@pytest.fixture(scope="module")
def stance() -> np.ndarray:
    return default_stance_sole("left")


@pytest.fixture(scope="module")
def step(planner, stance):
    """A 10 cm, 0.5 s, 3 cm clearance step of the left leg through the default stance."""
    req = SwingRequest("left", stance + np.array([-0.05, 0, 0]), stance + np.array([0.05, 0, 0]), 0.5, 0.03)
    return planner.plan(req)


def independent_check(plan, rate: float = RATE) -> dict:
    """Every requirement recomputed from the trajectory with Pinocchio; returns the worst values."""
    traj, req = plan.trajectory, plan.request
    chain = traj.chain
    s = traj.sample(rate)
    poses = [chain.placement(q) for q in s.q]
    pos = np.array([M.translation for M in poses])
    rot = np.array([M.rotation for M in poses])
    corners = pos[:, None, :] + np.einsum("mij,kj->mki", rot, CORNERS)
    return {
        "limit": max(float(np.max(chain.lower - s.q)), float(np.max(s.q - chain.upper))),
        "speed_ratio": float(np.max(np.abs(s.qd) / chain.velocity_limit)),
        "start_error": float(np.linalg.norm(pos[0] - req.start)),
        "end_error": float(np.linalg.norm(pos[-1] - req.end)),
        "rest": float(max(np.abs(s.qd[[0, -1]]).max(), np.abs(s.qdd[[0, -1]]).max())),
        "tilt": float(np.arccos(np.clip(rot[:, 2, 2], -1, 1)).max()),
        "min_centre_z": float(pos[:, 2].min()),
        "min_corner_z": float(corners[..., 2].min()),
        "mid_z": float(chain.fk(traj.q(traj.duration / 2))[2]),
        "pos": pos,
        "corners": corners,
    }


def assert_swing_ok(plan):
    req = plan.request
    c = independent_check(plan)
    assert c["limit"] <= LIMIT_TOL, f"a joint leaves its limits by {c['limit']:.3g} rad"
    assert c["speed_ratio"] <= 1.0 + 1e-9, f"peak speed is {c['speed_ratio']:.4f} x the motor limit"
    assert c["start_error"] <= 1e-6, f"the swing starts {c['start_error']:.2e} m from the requested start"
    assert c["end_error"] <= 1e-6, f"the swing ends {c['end_error']:.2e} m from the requested end"
    assert c["rest"] <= 1e-9, f"the swing does not start/end at rest: |qd|, |qdd| up to {c['rest']:.2e}"
    assert c["tilt"] <= req.tilt_tol + 1e-4, f"sole tilts {math.degrees(c['tilt']):.3f} deg > tolerance"
    assert c["mid_z"] >= req.clearance_z - 1e-6, (
        f"mid-swing sole at {c['mid_z']:.4f} m, below the clearance height {req.clearance_z:.4f} m"
    )
    return c


# ------------------------------------------------------------------------------------ happy paths
def test_step_meets_every_requirement_on_fine_samples(step):
    c = assert_swing_ok(step)
    ground = step.request.start[2]
    assert c["min_centre_z"] >= ground - 1e-6, f"sole centre dips {ground - c['min_centre_z']:.2e} m into the ground"
    assert c["min_corner_z"] >= ground - 1e-6, f"a sole corner dips {ground - c['min_corner_z']:.2e} m underground"
    assert step.report.ok, f"planner's own validation failed: {step.report.failed}"


def test_step_endpoints_are_the_flat_foot_poses_at_rest(step):
    q0, qd0, qdd0 = step.trajectory.evaluate(0.0)[:3]
    q1, qd1, qdd1 = step.trajectory.evaluate(step.trajectory.duration)[:3]
    assert np.allclose(q0, step.q_start, atol=1e-9), "trajectory does not start at the start pose"
    assert np.allclose(q1, step.q_end, atol=1e-9), "trajectory does not end at the end pose"
    assert np.abs(np.concatenate([qd0, qdd0, qd1, qdd1])).max() <= 1e-9, "end velocities/accelerations not 0"
    for q in (step.q_start, step.q_end):
        R = step.trajectory.chain.placement(q).rotation
        assert R[2, 2] >= math.cos(1e-6), "a level step must start and end exactly flat-footed"


def test_swing_is_smoother_than_the_baseline_curve_tracked_by_ik(planner, step):
    from poppy_ctrl.trajopt.baseline import SwingCurve, Tracker, track
    from poppy_ctrl.trajopt.trajectory import SampledTrajectory

    chain = step.trajectory.chain
    curve = SwingCurve.for_request(step.request, 0.0, 0.0)
    dt = 0.002
    times = np.arange(round(step.request.duration / dt) + 1) * dt
    qs = track(curve, times, Tracker(chain, "flat"), step.q_start)
    base = SampledTrajectory(chain, dt, qs).native_samples()
    opt = step.trajectory.sample(1 / dt)
    assert np.abs(opt.jerk).max() < np.abs(base.jerk).max(), "optimised peak jerk is not below the baseline's"


@settings(max_examples=30)
@given(
    length=st.floats(0.0, 0.15),
    lateral=st.floats(-0.01, 0.01),
    clearance=st.floats(0.01, 0.06),
    duration=st.floats(0.3, 1.0),
)
def test_random_grid_steps_meet_every_requirement(planner, stance, length, lateral, clearance, duration):
    req = SwingRequest(
        "left", stance + np.array([-length / 2, 0, 0]), stance + np.array([length / 2, lateral, 0]), duration, clearance
    )
    plan = planner.plan(req)
    c = assert_swing_ok(plan)
    assert c["min_centre_z"] >= req.start[2] - 1e-6, "sole centre below the ground"


def test_right_leg_swing_mirrors_the_left(planner):
    s = default_stance_sole("right")
    plan = planner.plan(SwingRequest("right", s + np.array([-0.05, 0, 0]), s + np.array([0.05, -0.01, 0]), 0.5, 0.02))
    assert_swing_ok(plan)
    assert plan.trajectory.joint_names[0] == "r_hip_x", "right swing must drive the right leg's joints"


def test_warm_start_from_a_neighbour_gives_the_cold_solution(planner, stance, step):
    req = SwingRequest("left", stance + np.array([-0.05, 0, 0]), stance + np.array([0.06, 0, 0]), 0.5, 0.03)
    warm = planner.plan(req, warm_from=step)
    cold = planner.plan(req)
    assert warm.attempts[0].start == "warm" and warm.attempts[0].success, f"warm start not used: {warm.attempts}"
    assert cold.attempts[0].start == "cold", "a plan without warm_from must start cold"
    t = np.linspace(0, 0.5, 101)
    dq = np.abs(warm.trajectory.q(t) - cold.trajectory.q(t)).max()
    assert dq < 1e-4, f"warm and cold solutions differ by {dq:.2e} rad: different local optima"
    assert_swing_ok(warm)


def test_step_over_a_cable_keeps_every_sole_corner_above_it(planner, stance):
    bar = Obstacle(0.0, 0.008, 0.005)
    req = SwingRequest(
        "left", stance + np.array([-0.085, 0, 0]), stance + np.array([0.105, 0, 0]), 0.8, 0.02, obstacles=(bar,)
    )
    plan = planner.plan(req)
    c = assert_swing_ok(plan)
    pts = np.concatenate([c["pos"][:, None, :], c["corners"]], axis=1)
    over = (pts[..., 0] >= bar.x0) & (pts[..., 0] <= bar.x1)
    top = req.start[2] + bar.height
    assert over.any(), "the sole never passes over the cable: the test step does not exercise it"
    depth = float(np.max(np.where(over, top - pts[..., 2], -np.inf)))
    assert depth <= 1e-6, f"a sole point passes {depth * 1000:.2f} mm inside the cable"


def test_step_up_lands_on_the_step_without_touching_its_edge(planner, stance):
    req = SwingRequest("left", stance + np.array([-0.055, 0, 0]), stance + np.array([0.105, 0, 0.01]), 0.8, 0.02)
    plan = planner.plan(req)
    c = assert_swing_ok(plan)
    edge = req.terrain()[0].x0
    ground = np.where(c["corners"][..., 0] < edge, req.start[2], req.end[2])
    gap = float(np.min(c["corners"][..., 2] - ground))
    assert gap >= -1e-6, f"a sole corner goes {-gap * 1000:.2f} mm into the step (edge at x={edge:.4f} m)"


def test_given_start_configuration_is_used_exactly(planner, step, stance):
    q0 = step.q_end  # chain a second step from where the first one ended
    req = SwingRequest("left", step.request.end, stance + np.array([0.02, 0, 0]), 0.4, 0.02, q_start=q0)
    plan = planner.plan(req)
    assert np.allclose(plan.trajectory.q(0.0), q0, atol=1e-12), "the given q_start was not the first pose"
    assert_swing_ok(plan)


# ------------------------------------------------------------------------------------ exports
def test_csv_export_has_the_documented_columns_and_values(step, tmp_path):
    path = tmp_path / "swing.csv"
    step.trajectory.to_csv(path, 50.0, units="deg")
    names = list(step.trajectory.joint_names)
    data = read_csv_columns(path, ["t", "foot_x", "foot_y", "foot_z", *names])
    assert data.shape == (26, 9), f"0.5 s at 50 Hz must give 26 rows of 9 columns, got {data.shape}"
    assert np.allclose(np.diff(data[:, 0]), 0.02), "CSV times are not uniform at 50 Hz"
    q = step.trajectory.q(data[:, 0])
    assert np.allclose(np.radians(data[:, 4:]), q, atol=1e-12), "CSV angles (deg) differ from the trajectory"
    feet = np.array([step.trajectory.chain.fk(qi) for qi in q])
    assert np.allclose(data[:, 1:4], feet, atol=1e-12), "CSV foot columns are not the sole positions"


def test_pypot_move_is_uniform_in_degrees_and_ends_at_rest(step, tmp_path):
    move = swing_move(step.trajectory, 50).to_dict()
    assert move["framerate"] == 50
    keys = list(move["positions"])
    times = np.array([float(k) for k in keys])
    assert keys[0] == "0.0" and keys[1] == "0.02", f"keys must be elapsed seconds as strings, got {keys[:3]}"
    assert np.allclose(np.diff(times), 0.02) and np.diff(times).max() <= MAX_GAP_S, "keys not uniformly 1/50 s"
    assert times[-1] >= step.trajectory.duration, "the move stops before the swing ends"
    frame = move["positions"]["0.2"]
    assert sorted(frame) == sorted(LEG_JOINTS), "a frame must hold every leg joint (the stance leg too)"
    q, qd = step.trajectory.evaluate(0.2)[:2]
    for k, name in enumerate(step.trajectory.joint_names):
        deg, dps = frame[name]
        assert deg == pytest.approx(math.degrees(q[k]), abs=1e-9), f"{name} position is not in degrees"
        assert dps == pytest.approx(math.degrees(qd[k]), abs=1e-9), f"{name} speed is not in deg/s"
    stance = [j for j in LEG_JOINTS if j not in step.trajectory.joint_names]
    for j in stance:
        held = {move["positions"][k][j][0] for k in keys}
        assert len(held) == 1 and move["positions"]["0.2"][j][1] == 0.0, f"stance joint {j} is not held still"
    assert all(abs(v[1]) <= 1e-9 for v in move["positions"][keys[-1]].values()), "the last frame is not at rest"
    path = tmp_path / "move.json"
    write_pypot_move(path, step.trajectory)
    assert json.loads(path.read_text()) == json.loads(json.dumps(move)), "written file differs from the move"
    with pytest.raises(InvalidInput, match="framerate"):
        swing_move(step.trajectory, 2)


# ------------------------------------------------------------------------------------ failures
def test_unreachable_target_is_invalid_input_naming_it(planner, stance):
    with pytest.raises(InvalidInput, match=r"end sole position \[0\.3.*out of reach"):
        planner.plan(SwingRequest("left", stance, np.array([0.3, 0.071, -0.3]), 0.5, 0.03))


def test_lateral_offset_under_the_hip_beyond_the_tilt_cone_is_invalid_input(planner, stance):
    with pytest.raises(InvalidInput, match=r"tilted .* no ankle roll"):
        planner.plan(SwingRequest("left", stance, stance + np.array([0, 0.05, 0]), 0.5, 0.03))


def test_clearance_the_leg_cannot_give_raises_trajectory_infeasible(planner, stance):
    req = SwingRequest("left", stance + np.array([-0.05, 0, 0]), stance + np.array([0.05, 0, 0]), 0.5, 0.2)
    with pytest.raises(TrajectoryInfeasible) as info:
        planner.plan(req)
    e = info.value
    assert e.requirement == "clearance", f"expected the clearance to be named, got {e.requirement!r}: {e}"
    assert e.status, "the solver status must be kept"
    assert "clearance" in str(e)


def test_too_fast_swing_raises_trajectory_infeasible(planner, stance):
    req = SwingRequest("left", stance + np.array([-0.075, 0, 0]), stance + np.array([0.075, 0, 0]), 0.05, 0.03)
    with pytest.raises(TrajectoryInfeasible) as info:
        planner.plan(req)
    assert info.value.requirement in ("speed limits", "clearance"), f"named {info.value.requirement!r}"


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"start": [np.nan, 0.07, -0.36]}, "NaN"),
        ({"duration": -0.5}, "duration = -0.5"),
        ({"duration": 0.0}, "duration = 0.0"),
        ({"clearance": -0.01}, "clearance = -0.01"),
        ({"clearance": math.inf}, "clearance = inf"),
        ({"end": [0.1, 0.07]}, "3-vector"),
        ({"tilt_tol": 2.0}, "tilt_tol"),
        ({"end_yaw": 4.0}, "end_yaw"),
        ({"obstacles": ((0.0, 0.01, 0.02),)}, "not an Obstacle"),
    ],
)
def test_bad_requests_are_invalid_input_naming_the_value(stance, kwargs, match):
    base = {"side": "left", "start": stance, "end": stance + np.array([0.05, 0, 0]), "duration": 0.5, "clearance": 0.03}
    base.update(kwargs)
    with pytest.raises(InvalidInput, match=match):
        SwingRequest(**base)


def test_unknown_side_names_the_choices(stance):
    with pytest.raises(UnknownName, match=r'side "middle" is not one of \[.left., .right.\]'):
        SwingRequest("middle", stance, stance, 0.5, 0.03)


def test_obstacle_under_a_resting_foot_is_rejected(stance):
    with pytest.raises(InvalidInput, match="overlaps the start sole"):
        SwingRequest("left", stance, stance + np.array([0.1, 0, 0]), 0.5, 0.03, obstacles=(Obstacle(0.0, 0.01, 0.01),))
    with pytest.raises(InvalidInput, match=r"x0 = 0\.02 must be less than x1"):
        Obstacle(0.02, 0.01, 0.01)
    with pytest.raises(InvalidInput, match="needs the end sole fully past the edge"):
        SwingRequest("left", stance, stance + np.array([0.05, 0, 0.02]), 0.5, 0.03).terrain()


def test_validator_rejects_a_trajectory_that_misses_a_requirement(step):
    import dataclasses

    higher = dataclasses.replace(step.request, clearance=step.request.clearance + 0.01)
    report = validate(step.trajectory, higher, step.q_start, step.q_end)
    assert not report.ok and [c.name for c in report.failed] == ["clearance"], f"got {report.failed}"
    flatter = dataclasses.replace(step.request, tilt_tol=1e-6)
    wobbly = step.report.max_tilt > 2e-4
    report = validate(step.trajectory, flatter, step.q_start, step.q_end)
    assert report.ok is not wobbly, "the flatness check ignores a tilt above the tolerance"


def test_trajectory_rejects_times_outside_the_swing(step):
    with pytest.raises(InvalidInput, match="times must be in"):
        step.trajectory.q(0.6)


def test_nlp_structure_options_are_validated(robot):
    chain = robot.chain("pelvis", "l_sole")
    with pytest.raises(InvalidInput, match="even integer"):
        SwingNLP(chain, intervals=7)
    with pytest.raises(UnknownName, match="NLP solver"):
        SwingNLP(chain, solver="snopt")


def test_benchmark_grid_file_loads_and_rejects_typos(tmp_path):
    grid = load_grid()
    steps = grid.steps()
    assert len(steps) == 4 * 3 * 3 * 3 + len(grid.cases), f"grid has {len(steps)} steps"
    assert {s.request.duration for s in steps} >= {0.3, 0.5, 1.0}
    bad = tmp_path / "g.toml"
    bad.write_text(
        'kind = "swing_grid"\nschema = 1\nname = "x"\n[stance]\nside = "left"\n'
        "[grid]\nlength_m = [0.1]\nlateral_m = [0.0]\n"
        "clearance_m = [0.03]\nduration_s = [0.5]\ndurations = [1]\n"
    )
    with pytest.raises(GridFileError, match=r"unknown key\(s\) \['durations'\]"):
        load_grid(bad)


def test_benchmark_smoke_writes_csv_then_markdown(tmp_path):
    import csv
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "experiments" / "swing_benchmark.py"
    spec = importlib.util.spec_from_file_location("swing_benchmark", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    assert bench.main(["--smoke", "--out", str(tmp_path)]) == 0
    rows = list(csv.DictReader((tmp_path / "swing_benchmark.csv").open()))
    assert [r["status"] for r in rows] == ["solved"] * len(rows), f"smoke steps not all solved: {rows}"
    assert all(r["opt_failed_checks"] == "" for r in rows), "an optimised swing failed a check"
    assert any(r["warm_ms"] for r in rows), "no warm solve was measured"
    md = (tmp_path / "swing_benchmark.md").read_text()
    assert "| steps | invalid input" in md and "CPU:" in md and "casadi" in md, "report misses tables/versions"


def test_a_finer_transcription_is_tried_when_the_coarse_one_fails(stance):
    from poppy_ctrl.trajopt import SwingOptions

    # 4 intervals leave one jerk per joint free after the rest conditions: too few for a 6 cm clearance.
    coarse = SwingPlanner(options=SwingOptions(intervals=4, refine_intervals=12, fallback=None))
    req = SwingRequest("left", stance + np.array([-0.05, 0, 0]), stance + np.array([0.05, 0, 0]), 0.5, 0.06)
    plan = coarse.plan(req)
    first, last = plan.attempts[0], plan.attempts[-1]
    assert first.intervals == 4 and not first.success, f"the 4-interval solve should fail: {plan.attempts}"
    assert last.intervals == 12 and last.success, f"the refined solve should succeed: {plan.attempts}"
    assert plan.trajectory.N == 12
    assert_swing_ok(plan)
