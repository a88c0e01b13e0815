"""The CoM height profile: its schema, the CoM plan's ZMP with a time-varying height, and the shipped walk
that uses it (checked independently, its CoM height read back from the written CSV)."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from poppy_ctrl.kinematics.robot import RobotModel
from poppy_ctrl.scenarios.kinds import TaskFileError
from poppy_ctrl.scenarios.walk import load_walk_scenario
from poppy_ctrl.walking import WalkTrajectory, check_walk
from poppy_ctrl.walking.com_plan import HeightProfile, height_profile, plan_com
from poppy_ctrl.walking.footsteps import Timing, support_sequence, walk_command

ROOT = Path(__file__).resolve().parents[1]
RISING = ROOT / "tasks" / "walk_forward_rising_real.toml"
G = 9.81  # [m/s^2] this test's own gravity
ZMP_AGREE = 2e-4  # [m] the plan's ZMP against the one recomputed from its CoM by finite differences
HEIGHT_FOLLOW = 1.5e-3  # [m] the written CoM height against the profile
TIMING = Timing(single=0.6, double=0.3, start=0.6, end=0.6)


def _scenario(tmp_path, profile: str, timing: str = "") -> Path:
    p = tmp_path / "s.toml"
    p.write_text(f'kind = "walk"\nschema = 1\nname = "t"\n[walk]\nsteps = 2\n{timing}[motion]\n{profile}')
    return p


@pytest.mark.parametrize(
    ("profile", "timing", "message"),
    [
        ("[motion.com_profile]\nsingle_rise = 0.003\nheight = 1\n", "",
         '"motion.com_profile.height" is not a known key'),
        ("[motion.com_profile]\nsingle_rise = 'up'\n", "",
         '"motion.com_profile.single_rise" = \'up\' must be a number in [-0.01, 0.01]'),
        ("[motion.com_profile]\nsingle_rise = 0.05\n", "",
         '"motion.com_profile.single_rise" = 0.05 is outside the allowed range [-0.01, 0.01]'),
        ("[motion.com_profile]\nrise_time = 0.1\n", "", '"motion.com_profile.single_rise" is required'),
        ("[motion.com_profile]\nsingle_rise = 0.003\nrise_time = 0.2\n", "",
         '"motion.com_profile.rise_time" = 0.2 is outside the allowed range [0.05, 0.15]'),
        ("[motion.com_profile]\nsingle_rise = 0.003\nrise_time = 0.3\n", "[timing]\ndouble = 1.0\nstart = 0.25\n",
         '"motion.com_profile.rise_time" = 0.3 is outside the allowed range [0.05, 0.25]'),
        ("[motion.com_profile]\nsingle_rise = 0.003\n", "[timing]\ndouble = 0.06\n", '"motion.com_profile" needs'),
        ("com_profile = 0.003\n", "", '"motion.com_profile" must be a table'),
    ],
)  # fmt: skip
def test_profile_schema_errors_name_the_key_and_the_allowed_range(tmp_path, profile, timing, message):
    with pytest.raises(TaskFileError) as e:
        load_walk_scenario(_scenario(tmp_path, profile, timing))
    assert message in str(e.value)


def test_profile_loads_into_the_spec_and_defaults_to_constant(tmp_path):
    spec = load_walk_scenario(_scenario(tmp_path, "[motion.com_profile]\nsingle_rise = -0.002\n")).spec
    assert (spec.com_single_rise, spec.com_rise_time) == (-0.002, 0.15)
    assert load_walk_scenario(_scenario(tmp_path, "")).spec.com_single_rise == 0.0


def _phases():
    left, right, steps = walk_command(3, 0.04, 0.142)
    return support_sequence(left, right, steps, TIMING), steps


def test_height_profile_is_high_in_single_support_and_smooth():
    phases, _ = _phases()
    z0, rise, rt = 0.5, 0.004, 0.12
    hp = height_profile(phases, z0, rise, rt)
    t = np.linspace(0.0, phases[-1].t1, 4001)
    z, zd, zdd = hp.at(t)
    for ph in phases:
        inside = (t >= ph.t0) & (t <= ph.t1)
        if ph.kind != "double":
            np.testing.assert_allclose(z[inside], z0 + rise, atol=1e-12)
        else:  # the middle of every double support (and the stands' far ends) at the base height
            far = (t >= ph.t0 + rt) & (t <= ph.t1 - rt)
            np.testing.assert_allclose(z[far], z0, atol=1e-12)
    dt = t[1] - t[0]
    np.testing.assert_allclose(np.gradient(z, dt), zd, atol=2e-4)
    np.testing.assert_allclose(np.gradient(zd, dt), zdd, atol=2e-2)
    jerk = rise * 60 / rt**3  # [m/s^3] the quintic blend's peak jerk
    assert np.abs(np.diff(zdd)).max() < 1.05 * jerk * dt, "z'' continuous: no jump between samples"
    assert np.abs(zdd).max() == pytest.approx(rise * 5.7735 / rt**2, rel=1e-3), "quintic blend's peak z''"


def test_height_profile_rejects_a_rise_time_that_does_not_fit():
    phases, _ = _phases()
    with pytest.raises(Exception, match="rise_time"):
        height_profile(phases, 0.5, 0.003, 0.2)  # double support 0.3 s < 2 x 0.2 s


def test_com_plan_zmp_uses_the_varying_height():
    """The plan's ZMP is c - z / (g + z'') c'', recomputed here from the plan's CoM alone (finite differences),
    inside the shrunk soles, and measurably different from the constant-height pendulum's."""
    phases, steps = _phases()
    z0, rise, margin = 0.5, 0.01, 0.01
    hp = height_profile(phases, z0, rise, 0.1)
    plan = plan_com(phases, hp, 0.145, 0.05, margin, np.zeros(2), np.array([steps[-1].pose.x, 0.0]))
    dt = 1e-3
    t = np.arange(dt, plan.duration - dt / 2, dt)
    com = plan.com(t)
    before, after = plan.com(t - dt), plan.com(t + dt)
    acc = (after - 2 * com + before) / dt**2
    zmp = com[:, :2] - (com[:, 2] / (G + acc[:, 2]))[:, None] * acc[:, :2]
    interior = np.ones(len(t), bool)
    for ph in phases:  # the jerk (and so c'') is piecewise: skip the knots' neighbourhoods
        interior &= np.abs(t - ph.t0) > 2 * dt
    assert np.abs(zmp - plan.zmp(t))[interior].max() < ZMP_AGREE
    np.testing.assert_allclose(com[:, 2], hp.at(t)[0], atol=1e-12)
    constant = com[:, :2] - z0 / G * acc[:, :2]
    assert np.abs(constant - plan.zmp(t)).max() > 10 * ZMP_AGREE, "the height's motion changes the ZMP"
    for ph in phases:
        if ph.kind == "double":
            continue
        sole = ph.stance()[0]
        inside = (t > ph.t0 + 0.01) & (t < ph.t1 - 0.01)
        assert np.all(np.abs(plan.zmp(t[inside])[:, 1] - sole.y) <= 0.025 - margin + 2e-3)
    c_const = plan_com(phases, HeightProfile.constant(z0), 0.145, 0.05, margin, np.zeros(2),
                       np.array([steps[-1].pose.x, 0.0]))  # fmt: skip
    c_float = plan_com(phases, z0, 0.145, 0.05, margin, np.zeros(2), np.array([steps[-1].pose.x, 0.0]))
    np.testing.assert_allclose(c_const.states, c_float.states, atol=1e-12)


def test_rising_walk_passes_the_checks_and_its_csv_com_follows_the_profile(tmp_path, cli):
    out = tmp_path / "walk.csv"
    r = cli(["walk", str(RISING), "--out", str(out)], cwd=ROOT)  # in-process: the walk CSV is this test's input
    assert r.returncode == 0, r.stderr
    sc = load_walk_scenario(RISING)
    spec = sc.spec
    assert spec.com_single_rise > 0
    robot = RobotModel.default("lumped", floating=True, model=spec.model)
    traj = WalkTrajectory.read_csv(out, robot)
    rep = check_walk(traj, robot, zmp_margin=0.005, torque_ratio_max=0.7, clearance=spec.clearance)
    assert rep.passed, [c.message() for c in rep.failed]
    with out.open(newline="") as f:
        rows = list(csv.DictReader(line for line in f if not line.startswith("#")))
    t = np.array([float(row["t"]) for row in rows])
    z = np.array([float(row["com_z"]) for row in rows])
    phases = support_sequence(spec.left, spec.right, list(spec.steps), spec.timing)
    # The written CoM is the model's (forward kinematics of the written configurations).
    m, d = robot.model, robot.model.createData()
    np.testing.assert_allclose(z[::25], [pin.centerOfMass(m, d, q)[2] for q in traj.q[::25]], atol=1e-6)
    profile = height_profile(phases, z[0], spec.com_single_rise, spec.com_rise_time).at(t)[0]
    assert np.abs(z - profile).max() < HEIGHT_FOLLOW
    single = np.array([row["phase"] != "double" for row in rows])
    assert z[single].mean() - z[0] > 0.8 * spec.com_single_rise, "the CoM is higher in single support"
