"""Honest refusals (issue 17, section 3): the walk gate's own thresholds each have a walk that fails only that
check, and an infeasible request is refused with one line naming the parameter to change and the feasible
limit nearby, found by bisection (the limit passes; just beyond it does not).

The gate (poppy_ctrl.walking.checked) sets two thresholds of its own, ZMP_MARGIN and TORQUE_RATIO_MAX; the
other checks use check_walk's defaults, which tests/test_walk_checks.py breaks one by one on synthetic walks and
which this file breaks at the gate: by a scenario where a walk fails it alone (zmp, torque, joint_speed,
slip_position), else by a generated walk perturbed in exactly that quantity (ground, touchdown_height,
slip_rotation, touchdown_tilt, clearance, joint_limits). Friction and contact_split fail only with zmp or torque on
this robot (docs/walking.md: a tangential force past the cone moves the ZMP 0.16-0.22 m from the CoM unless the
stance leg carries ~8 N m); real_range is not a gate check.
"""

from __future__ import annotations

import dataclasses
import math
import re

import numpy as np
import pytest

from poppy_ctrl.exceptions import WalkInfeasible
from poppy_ctrl.scenarios.walk import load_walk_scenario
from poppy_ctrl.walking import checked
from poppy_ctrl.walking.checked import BISECTION_TOL, try_walk, walk_or_refuse
from poppy_ctrl.walking.footsteps import Timing
from poppy_ctrl.walking.generator import WalkGenerator

# A planned ZMP on the polygon's edge (zmp_margin 0): the multibody ZMP comes 3.7 mm inside, between a tenth of
# the gate's 5 mm and the 5 mm themselves.
ZMP_EDGE = ("tasks/walk_in_place_paper.toml", {"zmp_margin": 0.0})
# A CoM 16 mm below the real model's nominal stance: peak knee torque 0.80 of stall (gate: 0.7), all else passes.
LOW_COM = ("tasks/walk_in_place_real.toml", {"com_height": 0.505})
TORQUE_SLACK = 1.25  # the low-CoM walk's peak ratio stays below this many times the gate's (machine differences)
# check_walk's defaults the gate keeps: 6 cm steps in 0.3 s swings (paper) need more than the motors' no-load speed;
# straight knees (5 deg, real model) let a stance sole slip 0.9 mm (allowed: 0.5 mm). Each fails only that check.
FAST_STEPS = ("paper", {"steps": 4, "length": 0.06}, {"single": 0.3})
STRAIGHT_KNEES = ("real", {"steps": 4}, {}, {"knee": math.radians(5.0)})
SPEED_SLACK = 1.5  # the fast walk's peak speed ratio stays below this many times the limit
SLIP_SLACK = 4.0  # the straight-knee walk's slip stays below this many times the allowed slip


def _spec(case):
    path, changes = case
    spec = load_walk_scenario(path).spec
    return dataclasses.replace(spec, **changes)


@pytest.fixture(scope="module")
def generators():
    return {m: WalkGenerator(m) for m in ("paper", "real")}


def _command_spec(case):
    """A WalkSpec from a walk command: (model, walk_command kwargs, Timing changes[, WalkSpec changes])."""
    from poppy_ctrl.model import params as P
    from poppy_ctrl.walking.footsteps import Timing, walk_command
    from poppy_ctrl.walking.generator import WalkSpec

    model, command, timing, *more = case
    left, right, steps = walk_command(width=2 * P.GEOMETRIES[model].sole_lateral, **{"length": 0.0, **command})
    t = Timing(**{"single": 0.6, "double": 0.3, "start": 0.8, "end": 0.8, **timing})
    return WalkSpec(left, right, tuple(steps), t, model=model, **(more[0] if more else {}))


@pytest.mark.parametrize(
    "case, check, slack", [(FAST_STEPS, "joint_speed", SPEED_SLACK), (STRAIGHT_KNEES, "slip_position", SLIP_SLACK)]
)
def test_the_gate_refuses_a_walk_that_fails_only_one_of_the_checkers_defaults(generators, case, check, slack):
    spec = _command_spec(case)
    result = checked.checked_walk(spec, generator=generators[spec.model])
    assert [c.name for c in result.report.failed] == [check]
    worst, limit = result.report.check(check).worst, result.report.check(check).limit
    assert limit < worst < slack * limit, (worst, limit)


def test_the_gate_refuses_a_walk_that_fails_only_its_zmp_margin(generators):
    spec = _spec(ZMP_EDGE)
    result = checked.checked_walk(spec, generator=generators[spec.model])
    assert [c.name for c in result.report.failed] == ["zmp"]
    margin = result.report.min_zmp_margin
    assert checked.ZMP_MARGIN / 10 < margin < checked.ZMP_MARGIN, margin  # a tenfold looser gate would pass it


def test_the_gate_refuses_a_walk_that_fails_only_its_torque_ratio(generators):
    spec = _spec(LOW_COM)
    result = checked.checked_walk(spec, generator=generators[spec.model])
    assert [c.name for c in result.report.failed] == ["torque"]
    peak = max(result.report.peak_torque_ratio.values())
    assert checked.TORQUE_RATIO_MAX < peak < TORQUE_SLACK * checked.TORQUE_RATIO_MAX, peak


# ---- the checks no generated walk fails alone: a generated walk perturbed in exactly that quantity, through the
# gate's own entry point (checked.check_generated). The generator tracks flat, planted soles with a QP that keeps
# every joint inside its limits, so these checks pass on every walk it makes by construction; each perturbation
# below moves one quantity just past its threshold and leaves every other check passing.
# 4 steps in place at the timing and knees the perturbations were sized for (0.6 s single support, 20 deg knees;
# the shipped file's 0.4 s swing makes the hip bump past its limit also a joint-speed failure)
GATE_TIMING = Timing(single=0.6, double=0.3, start=0.8, end=0.8)
GATE_WALK = ("tasks/walk_in_place_paper.toml", {"timing": GATE_TIMING, "knee": math.radians(20.0)})
GROUND_SINK = 3e-4  # [m] the whole walk lowered: 3x check_walk's ground tolerance (0.1 mm)
HOVER = 1.5e-3  # [m] the whole walk raised: every touchdown 1.5x check_walk's touchdown height (1 mm) above
SLIP_YAW = math.radians(0.15)  # [rad] the robot yawed about the stance sole during one single support (allowed 0.1)
TILT = math.radians(1.3)  # [rad] the whole walk pitched about the first left sole (touchdown tilt allowed: 1 deg)
ANKLE_DIP = 0.04  # [rad] the swing ankle pitched mid-swing in one single support: its toe dips 2 mm
JOINT_EXCESS = math.radians(0.5)  # [rad] the swing hip yawed this far past its limit mid-swing (limit slack 1e-9)


@pytest.fixture(scope="module")
def gate_walk(generators):
    spec = _spec(GATE_WALK)
    walk = generators[spec.model].generate(spec)
    assert checked.check_generated(walk).report.passed
    return walk


def _single_supports(walk):
    from poppy_ctrl.walking.trajectory import support_phases

    return [ph for ph in support_phases(walk.phase) if len(ph.swing) == 1]


def _bumped(walk, joint: str, phase, amplitude: float):
    """``walk`` with ``joint`` [rad] raised by ``amplitude`` sin^2 over ``phase`` (0 at its ends: the touchdown and
    lift-off samples are the generated ones)."""
    q = walk.q.copy()
    j = 7 + list(walk.robot.model.names[2:]).index(joint)
    n = phase.stop - phase.start
    q[phase.start : phase.stop, j] += amplitude * np.sin(np.pi * np.arange(n) / n) ** 2
    return dataclasses.replace(walk, q=q)


def _moved(walk, rotation_of, pivot, lift: float = 0.0):
    """``walk`` with the whole robot (its floating base) rotated by ``rotation_of(k)`` (3, 3) about ``pivot`` (3,)
    [m] at sample k and raised ``lift`` [m]; the joints unchanged."""
    import pinocchio as pin

    q = walk.q.copy()
    for k in range(len(q)):
        R = rotation_of(k)
        q[k, :3] = pivot + R @ (q[k, :3] - pivot) + [0.0, 0.0, lift]
        quat = pin.Quaternion(R @ pin.Quaternion(q[k, 6], q[k, 3], q[k, 4], q[k, 5]).matrix())
        q[k, 3:7] = [quat.x, quat.y, quat.z, quat.w]
    return dataclasses.replace(walk, q=q)


def _sunk(walk):
    return _moved(walk, lambda k: np.eye(3), np.zeros(3), -GROUND_SINK), GROUND_SINK


def _hovering(walk):
    return _moved(walk, lambda k: np.eye(3), np.zeros(3), HOVER), HOVER


def _yawed_in_single_support(walk):
    import pinocchio as pin

    ph = _single_supports(walk)[1]
    pivot = walk.robot.frame_placement(walk.q[ph.start], ph.stance[0]).translation.copy()
    n = ph.stop - ph.start

    def rotation(k):
        f = min(1.0, max(0.0, (k - ph.start) / n))  # ramped over the phase, then held: one slip, no other contact's
        return pin.rpy.rpyToMatrix(0.0, 0.0, SLIP_YAW * (1 - math.cos(math.pi * f)) / 2)

    return _moved(walk, rotation, pivot), SLIP_YAW


def _pitched(walk):
    """Pitched by TILT about the first left sole and raised so that no sole corner goes below the ground."""
    import pinocchio as pin

    from poppy_ctrl.walking.checks import sole_rectangle

    pivot = walk.robot.frame_placement(walk.q[0], "l_sole").translation.copy()
    half = max(abs(sole_rectangle(walk.robot, "l_sole")[:2]))  # [m] the sole's longest reach from its frame
    R = pin.rpy.rpyToMatrix(0.0, TILT, 0.0)
    return _moved(walk, lambda k: R, pivot, half * math.sin(TILT)), TILT


def _low_swing(walk):
    ph = _single_supports(walk)[1]
    return _bumped(walk, f"{ph.swing[0][0]}_ankle_y", ph, ANKLE_DIP), walk.spec.clearance


def _hip_past_its_limit(walk):
    ph = _single_supports(walk)[1]
    joint = f"{ph.swing[0][0]}_hip_z"
    j = 7 + list(walk.robot.model.names[2:]).index(joint)
    upper = walk.robot.model.upperPositionLimit[j]
    return _bumped(walk, joint, ph, upper - walk.q[ph.start : ph.stop, j].max() + JOINT_EXCESS), JOINT_EXCESS


PERTURBED = {
    # check: (the perturbation, returning the walk and the quantity it sets; how the check's worst compares with it)
    "ground": (_sunk, lambda worst, x: -x - 1e-6 < worst < -0.5 * x),
    "touchdown_height": (_hovering, lambda worst, x: 0.5 * x < worst < x + 1e-6),
    "slip_rotation": (_yawed_in_single_support, lambda worst, x: 0.9 * x < worst < x + 1e-9),
    "touchdown_tilt": (_pitched, lambda worst, x: 0.9 * x < worst < 1.1 * x),
    "clearance": (_low_swing, lambda worst, x: 0.5 * x < worst < x),
    "joint_limits": (_hip_past_its_limit, lambda worst, x: 0.0 < worst <= x),
}


@pytest.mark.parametrize("check", sorted(PERTURBED))
def test_the_gate_refuses_a_generated_walk_perturbed_past_only_one_check(gate_walk, check):
    perturb, agrees = PERTURBED[check]
    walk, amount = perturb(gate_walk)
    result = checked.check_generated(walk)
    report = result.report
    assert [c.name for c in report.failed] == [check], [c.message() for c in report.failed]
    assert agrees(report.check(check).worst, amount), (report.check(check).worst, amount)
    with pytest.raises(WalkInfeasible) as e:  # the refusal try_walk gives: the check, its time and foot or joint
        report.raise_if_failed()
    assert e.value.requirement == check and str(e.value).startswith(f"walk check {check} FAILED"), str(e.value)
    assert "\n" not in str(e.value) and e.value.where in str(e.value)


def _passes(spec, gen) -> bool:
    """Whether ``spec`` walks; a value the model cannot take at all (InvalidInput) does not."""
    from poppy_ctrl.exceptions import InvalidInput

    try:
        return try_walk(spec, generator=gen).passed
    except InvalidInput:
        return False


def _limit(message: str, pattern: str) -> float:
    m = re.search(pattern, message)
    assert m, message
    return float(m.group(1))


def test_a_zmp_refusal_names_zmp_margin_and_the_smallest_margin_that_passes(generators):
    spec = _spec(ZMP_EDGE)
    gen = generators[spec.model]
    with pytest.raises(WalkInfeasible) as e:
        walk_or_refuse(spec, generator=gen)
    message = str(e.value)
    assert "\n" not in message and e.value.requirement == "zmp"
    assert message.startswith("zmp_margin 0.0000 m: the smallest planned ZMP margin that passes is "), message
    assert "walk check zmp FAILED" in message and ("l_sole" in message or "r_sole" in message), message
    lim = _limit(message, r"passes is ([0-9.]+) m")
    assert try_walk(dataclasses.replace(spec, zmp_margin=lim), generator=gen).passed
    below = lim - BISECTION_TOL["zmp_margin"]  # the grid point below the limit was tried and failed
    assert not try_walk(dataclasses.replace(spec, zmp_margin=below), generator=gen).passed


def test_a_com_height_refusal_names_the_feasible_range(generators):
    # The scenario loader refuses a com_height outside the model's walking range; the API bisects it per request.
    spec = dataclasses.replace(load_walk_scenario("tasks/walk_in_place_real.toml").spec, com_height=0.45)
    with pytest.raises(WalkInfeasible) as e:
        walk_or_refuse(spec, generator=generators["real"])
    err = str(e.value)
    m = re.search(r"com_height 0.450 m: feasible ([0-9.]+)-([0-9.]+) m on the real model with these steps", err)
    assert m and "\n" not in err and "lengthen the phases" not in err, err
    lo, hi = float(m.group(1)), float(m.group(2))
    assert 0.45 < lo < hi < 0.7
    gen = generators["real"]
    grid = BISECTION_TOL["com_height"]
    for z, passes in ((lo, True), (hi, True), (lo - grid, False), (hi + grid, False)):  # the limits and beyond
        assert _passes(dataclasses.replace(spec, com_height=z), gen) == passes, z


def test_a_step_length_refusal_names_the_longest_step_that_passes(generators, tmp_path):
    scenario = tmp_path / "long.toml"
    scenario.write_text(
        'kind = "walk"\nschema = 1\nname = "long"\nmodel = "real"\n[walk]\nsteps = 4\nlength = 0.08\n'
        "[timing]\nsingle = 0.3\ndouble = 0.1\n"
    )
    spec = load_walk_scenario(scenario).spec
    with pytest.raises(WalkInfeasible) as e:
        walk_or_refuse(spec, generator=generators["real"])
    message = str(e.value)
    assert message.startswith("length 0.080 m: the longest step these timings allow is "), message
    lim = _limit(message, r"allow is ([0-9.]+) m")
    assert 0.0 < lim < 0.08
    assert try_walk(checked._scaled_steps(spec, lim / 0.08), generator=generators["real"]).passed
    longer = (lim + BISECTION_TOL["step"]) / 0.08  # 1 mm longer steps fail
    assert not try_walk(checked._scaled_steps(spec, longer), generator=generators["real"]).passed


def test_a_knee_refusal_names_the_least_flexion_that_passes(generators):
    spec = _command_spec(STRAIGHT_KNEES)
    with pytest.raises(WalkInfeasible) as e:
        walk_or_refuse(spec, generator=generators["real"])
    message = str(e.value)
    assert message.startswith("knee_deg 5.0: the least knee flexion these steps and timings allow is "), message
    assert "slip_position FAILED" in message, message
    lim = math.radians(_limit(message, r"allow is ([0-9]+) deg"))
    assert try_walk(dataclasses.replace(spec, knee=lim), generator=generators["real"]).passed
    assert not try_walk(dataclasses.replace(spec, knee=lim - math.radians(1)), generator=generators["real"]).passed


# Phases shorter than the walk allows (paper model, 4 steps in place): a 0.2 s swing needs more than the knees'
# no-load speed; a one-tick double support moves the ZMP within 1 mm of the sole's edge. A 20 deg turn on the spot
# per step (paper) brings the ZMP 0.45 mm inside the gate's 5 mm.
SHORT_PHASES = {"single": ("paper", {"steps": 4}, {"single": 0.2}), "double": ("paper", {"steps": 4}, {"double": 0.02})}
WIDE_TURN = ("paper", {"steps": 6, "turn": math.radians(20.0)}, {}, {"fit_turns": True})


@pytest.mark.parametrize("key", sorted(SHORT_PHASES))
def test_a_short_phase_refusal_names_the_shortest_that_passes(generators, key):
    spec = _command_spec(SHORT_PHASES[key])
    value = getattr(spec.timing, key)
    with pytest.raises(WalkInfeasible) as e:
        walk_or_refuse(spec, generator=generators[spec.model])
    message = str(e.value)
    assert message.startswith(f"{key} {value:.2f} s: the shortest {key} support these steps and timings allow is "), (
        message
    )
    assert "\n" not in message and "walk check" in message, message
    lim = _limit(message, r"allow is ([0-9.]+) s")
    tick = 1.0 / spec.rate  # the bisection's grid: one control tick

    def at(d):
        return dataclasses.replace(spec, timing=dataclasses.replace(spec.timing, **{key: d}))

    assert value < lim < checked.TIMING_DEFAULT[key]
    assert try_walk(at(lim), generator=generators[spec.model]).passed
    assert not try_walk(at(lim - tick), generator=generators[spec.model]).passed


def test_a_turn_refusal_names_the_largest_turn_that_passes(generators):
    spec = _command_spec(WIDE_TURN)
    with pytest.raises(WalkInfeasible) as e:
        walk_or_refuse(spec, generator=generators[spec.model])
    message = str(e.value)
    assert message.startswith("turn_deg 20.0: the largest turn per step these steps (0.000 m) and timings allow is "), (
        message
    )
    lim = _limit(message, r"allow is ([0-9.]+) deg")
    assert 10.0 <= lim < 20.0, message  # the advertised range walks

    def turned(deg):  # the same walk command, as a user would write it with turn_deg = deg
        model, command, timing, more = WIDE_TURN
        return _command_spec((model, {**command, "turn": math.radians(deg)}, timing, more))

    assert try_walk(turned(lim), generator=generators[spec.model]).passed
    assert not try_walk(turned(lim + BISECTION_TOL["turn_deg"]), generator=generators[spec.model]).passed


def test_a_spec_is_recognised_as_the_walk_command_it_walks():
    for path, (length, turn, lateral) in {
        "tasks/walk_arc_real.toml": (0.02, 5.0, 0.0),
        "tasks/walk_backward_arc_real.toml": (-0.03, -7.5, 0.0),
        "tasks/walk_diagonal_real.toml": (0.02, 0.0, 0.0075),
        "tasks/walk_side_paper.toml": (0.0, 0.0, 0.004),
    }.items():
        cmd = checked._as_command(load_walk_scenario(path).spec)
        assert cmd is not None, path
        assert cmd["length"] == pytest.approx(length) and math.degrees(cmd["turn"]) == pytest.approx(turn), path
        assert cmd["lateral"] == pytest.approx(lateral), path
    spec = load_walk_scenario("tasks/walk_arc_real.toml").spec
    moved = spec.steps[2].pose
    other = dataclasses.replace(spec.steps[2], pose=dataclasses.replace(moved, x=moved.x + 1e-3))
    assert checked._as_command(dataclasses.replace(spec, steps=(*spec.steps[:2], other, *spec.steps[3:]))) is None


FAST_COMMAND = ("0:0.1,0,0", 4.0)  # paper: 8 cm steps (the engine's clip at 0.089 m/s) load a knee past 0.7 of stall


def test_a_command_refusal_names_the_segments_parameter_and_its_limit(tmp_path, cli):
    """In this process (the ``cli`` fixture: exit code and stderr as the program gives them); the refusal as the
    installed program is tests/test_cli_walk.py's."""
    from poppy_ctrl.walking.engine import parse_commands

    text, duration = FAST_COMMAND
    out = tmp_path / "walk.csv"
    p = cli(["walk", "--command", text, "--duration", str(duration), "--out", str(out)])
    err = p.stderr.strip()
    assert p.returncode == 2 and len(err.splitlines()) == 1 and not out.exists(), err
    assert "--command segment 1 (from 0 s) vx 0.100 m/s: the fastest vx of it that passes is " in err, err
    assert "walk check torque FAILED" in err, err
    lim = _limit(err, r"passes is ([0-9.]+) m/s")
    assert checked.command_walk("paper", parse_commands(f"0:{lim},0,0"), duration).passed
    beyond = lim + checked.COMMAND_GRID["vx"]
    assert not checked.command_walk("paper", parse_commands(f"0:{beyond},0,0"), duration).passed


def _blocks(text: str, lang: str) -> list[str]:
    return re.findall(rf"^```{lang}\n(.*?)^```$", text, flags=re.M | re.S)


def test_the_tasks_readme_examples_walk_and_its_commands_run_as_written(tmp_path, cli):
    """tasks/README.md's example files (each walked, saved as NAME.toml) and its commands, exactly as written, in
    this process (the ``cli`` fixture, in the folder of the files: what ``python -m poppy_ctrl`` runs, without
    a process start-up per command; the installed program's own contract is tests/test_cli_contract.py's)."""
    import shlex
    import tomllib
    from pathlib import Path

    readme = (Path(__file__).resolve().parents[1] / "tasks" / "README.md").read_text()
    examples = _blocks(readme, "toml")  # the schema is a ```text block: every ```toml block is a file
    assert len(examples) >= 1
    names = []
    for text in examples:
        name = tomllib.loads(text)["name"]
        (tmp_path / f"{name}.toml").write_text(text)
        names.append(name)
    commands = [line for block in _blocks(readme, "sh") for line in block.strip().splitlines()]
    walked = {shlex.split(c)[2].removesuffix(".toml") for c in commands if shlex.split(c)[1] == "walk"}
    commands += [f"poppy-ctrl walk {n}.toml --out {n}.csv" for n in names if n not in walked]
    for line in commands:
        argv = shlex.split(line)
        assert argv[0] == "poppy-ctrl", line
        p = cli(argv[1:], cwd=tmp_path)
        assert p.returncode == 0, (line, p.stderr)
    for name in ("walk.csv", "walk.json", "sim.csv", "overlay.html"):
        assert (tmp_path / name).is_file(), name
