"""The public Python API of walking, sim, viewer and scenarios refuses bad arguments with the project's typed
errors naming the argument (issue 17, section 5): wrong types, NaN/inf, negative durations, zero rates,
unknown names, empty sequences. Example cases from the issue, then hypothesis over the arguments (the
project's seeded profile, tests/conftest.py): every call either works or raises InvalidInput/UnknownName.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from poppy_ctrl import arguments as arg
from poppy_ctrl.exceptions import InvalidInput, UnknownName
from poppy_ctrl.walking.checked import checked_walk
from poppy_ctrl.walking.footsteps import Footstep, SolePose, Timing, walk_command
from poppy_ctrl.walking.generator import WalkGenerator, WalkSpec

TIMING = Timing(single=0.6, double=0.3, start=0.6, end=0.6)
WIDTH = 0.142  # [m] the paper model's zero-pose width


def _spec(**changes) -> WalkSpec:
    left, right, steps = walk_command(2, 0.02, WIDTH)
    return replace(WalkSpec(left, right, tuple(steps), TIMING), **changes)


@pytest.fixture(scope="module")
def sm():
    from poppy_ctrl.sim.model import default_model

    return default_model()


@pytest.fixture(scope="module")
def stand(sm):
    from poppy_ctrl.sim.scenarios import synthesize

    return synthesize(sm, "stand", duration=1.0)


# ------------------------------------------------------------------------------- the cases, by name
@pytest.mark.parametrize(
    "call, message",
    [
        (lambda: Timing(single=-1, double=0.3, start=0.6, end=0.6), r"Timing.single = -1 s is outside \(0, inf\]"),
        (lambda: Timing(0.6, math.nan, 0.6, 0.6), "Timing.double = nan must be a finite number"),
        (lambda: Timing(0.6, 0.3, "0.6", 0.6), "Timing.start = '0.6' must be a number"),
        (lambda: _spec(rate=0), r"WalkSpec.rate = 0 Hz is outside \(0, inf\]"),
        (lambda: _spec(correction_passes=-1), r"WalkSpec.correction_passes = -1 is outside \[0, inf\]"),
        (lambda: _spec(correction_passes=1.5), "correction_passes = 1.5 must be an integer"),
        (lambda: _spec(zmp_margin=-0.1), r"WalkSpec.zmp_margin = -0.1 m is outside \[0, inf\]"),
        (lambda: _spec(steps=()), "WalkSpec.steps is empty"),
        (lambda: _spec(steps=[("left", 0.1)]), r"WalkSpec.steps\[0\] must be a Footstep"),
        (lambda: _spec(clearance=math.inf), "WalkSpec.clearance = inf must be a finite number"),
        (lambda: _spec(com_height=-0.5), "WalkSpec.com_height"),
        (lambda: _spec(left=(0, 0, 0)), "WalkSpec.left must be a SolePose"),
        (lambda: _spec(timing=(0.6, 0.3, 0.6, 0.6)), "WalkSpec.timing must be a Timing"),
        (lambda: checked_walk("x.toml"), "spec must be a WalkSpec; got a file name: load it with"),
        (lambda: checked_walk(_spec(), stepper="fast"), r'stepper "fast" is not one of \[.placo., .qp.\]'),
        (lambda: checked_walk(_spec(), generator="gen"), "generator must be a WalkGenerator"),
        (lambda: SolePose(0.0, math.nan, 0.0), "SolePose.y = nan"),
        (lambda: Footstep("middle", SolePose(0, 0, 0)), r'Footstep.side "middle" is not one of'),
        (lambda: walk_command(0, 0.02, WIDTH), r"steps = 0 is outside \[1, inf\]"),
        (lambda: walk_command("6", 0.02, WIDTH), "steps = '6' must be an integer"),
        (lambda: walk_command(4, 0.02, 0.0), r"width = 0.0 m is outside \(0, inf\]"),
        (lambda: WalkGenerator("robot"), 'model "robot" is not one of'),
    ],
)
def test_walking_api_refuses_bad_arguments_naming_them(call, message):
    with pytest.raises(InvalidInput, match=message):
        call()


def test_sim_api_refuses_bad_arguments_naming_them(sm, stand):
    from poppy_ctrl.sim.model import default_model
    from poppy_ctrl.sim.replay import Push, replay
    from poppy_ctrl.sim.robustness import largest_push
    from poppy_ctrl.sim.scenarios import synthesize
    from poppy_ctrl.sim.walk_csv import read_walk, walk_robot

    cases = [
        (lambda: replay(sm, "walk.csv"), '"walk.csv" is a file name: read it with poppy_ctrl.sim.walk_csv.read_walk'),
        (lambda: replay("sm", stand), "sm must be a SimModel"),
        (lambda: replay(sm, stand, goal_period=0), r"goal_period = 0 s is outside \(0, inf\]"),
        (lambda: replay(sm, stand, closed_loop=0.2), "closed_loop must be StabilizerGains or None"),
        (lambda: replay(sm, stand, pushes=[Push(5.0, 1.0, 0.0, 0.1)]), "starts after the run ends"),
        (lambda: replay(sm, stand, pushes=[(0.5, 1.0, 0.0, 0.1)]), "pushes must be Push"),
        (lambda: replay(sm, stand, model="robot"), 'model "robot" is not one of'),
        (lambda: default_model(p_gain=math.nan), "p_gain = nan must be a finite number"),
        (lambda: default_model(p_gain=0), r"p_gain = 0 is outside \[1, 254\]"),
        (lambda: default_model(timestep=0.0), r"timestep = 0.0 s is outside \(0, 0.01\]"),
        (lambda: default_model("robot"), 'model "robot" is not one of'),
        (lambda: largest_push(sm, stand, direction="up"), r'push direction "up" is not one of'),
        (lambda: largest_push(sm, stand, "forward", support="1"), "support = '1' must be an integer"),
        (lambda: Push("1", 0.0, 0.0, 0.1), "Push.t = '1' must be a number"),
        (lambda: synthesize(sm, "stand", duration=-1.0), r"duration = -1.0 s is outside"),
        (lambda: synthesize(sm, "stand", rate=0), r"rate = 0 Hz is outside"),
        (lambda: synthesize(sm, "dance"), 'scenario "dance" is not one of'),
        (lambda: read_walk(3), "walk file must be a file path"),
        (lambda: read_walk("w.csv", model="robot"), 'model "robot" is not one of'),
        (lambda: walk_robot("robot"), 'model "robot" is not one of'),
    ]
    for call, message in cases:
        with pytest.raises(InvalidInput, match=message):
            call()


def test_viewer_and_scenarios_api_refuse_bad_arguments_naming_them(tmp_path):
    from poppy_ctrl.scenarios.ik_targets import load_task_file
    from poppy_ctrl.scenarios.kinds import load_any
    from poppy_ctrl.scenarios.swing_grid import load_grid
    from poppy_ctrl.scenarios.walk import load_walk_scenario
    from poppy_ctrl.viewer.html import scene_html
    from poppy_ctrl.viewer.overlay import overlay_scene
    from poppy_ctrl.viewer.scene import build_scene, display_indices
    from poppy_ctrl.viewer.trajectory import read_trajectory

    cases = [
        (lambda: read_trajectory(3), "path must be a file path"),
        (lambda: read_trajectory("t.csv", units="grad"), 'units "grad" is not one of'),
        (lambda: read_trajectory("t.csv", model="robot"), 'model "robot" is not one of'),
        (lambda: build_scene("walk.csv"), "traj must be a Trajectory"),
        (lambda: overlay_scene("sim.csv", "walk.csv"), "sim must be a Trajectory"),
        (lambda: scene_html(None), "scene must be a Scene"),
        (lambda: display_indices(np.arange(3.0), "fast"), "display rate 'fast' must be a positive number"),
        (lambda: display_indices(np.arange(3.0), 0), "display rate 0 must be a positive number"),
        (lambda: load_walk_scenario(None), "path must be a file path"),
        (lambda: load_walk_scenario(""), 'path "" is not a file name'),
        (lambda: load_task_file(3), "path must be a file path"),
        (lambda: load_grid(b"grid.toml"), "path must be a file path"),
        (lambda: load_any(3.5), "path must be a file path"),
    ]
    for call, message in cases:
        with pytest.raises(InvalidInput, match=message):
            call()


# ------------------------------------------------------------------------------- property tests
ANY = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-(10**6), 10**6),
    st.text(max_size=5),
    st.none(),
    st.booleans(),
    st.lists(st.floats(), max_size=2),
)


def _is_real(v) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


@given(single=ANY, double=ANY, start=ANY, end=ANY)
def test_timing_is_built_exactly_when_every_duration_is_a_positive_finite_number(single, double, start, end):
    values = (single, double, start, end)
    ok = all(_is_real(v) and v > 0 for v in values)
    if ok:
        assert Timing(*values).single == single
    else:
        with pytest.raises(InvalidInput, match=r"Timing\.(single|double|start|end)"):
            Timing(*values)


FIELDS = {  # field: whether a value is valid
    "clearance": lambda v: _is_real(v) and v > 0,
    "com_height": lambda v: v is None or (_is_real(v) and v > 0),
    "com_single_rise": _is_real,
    "com_rise_time": lambda v: _is_real(v) and v > 0,
    "knee": lambda v: _is_real(v) and 0 < v <= math.pi,
    "zmp_margin": lambda v: _is_real(v) and v >= 0,
    "zmp_inward": lambda v: _is_real(v) and v >= 0,
    "rate": lambda v: _is_real(v) and v > 0,
    "model": lambda v: v in ("paper", "real"),
    "correction_passes": lambda v: isinstance(v, int) and not isinstance(v, bool) and v >= 0,
}


@given(field=st.sampled_from(sorted(FIELDS)), value=st.one_of(ANY, st.sampled_from(["paper", "real"])))
def test_walk_spec_accepts_exactly_the_valid_values_of_each_field(field, value):
    if FIELDS[field](value):
        assert getattr(_spec(**{field: value}), field) == value
    else:
        with pytest.raises(InvalidInput, match=field):
            _spec(**{field: value})


@given(
    steps=st.one_of(st.integers(-3, 8), ANY),
    length=ANY,
    width=st.one_of(st.just(WIDTH), ANY),
    turn=st.one_of(st.floats(-0.5, 0.5), ANY),
)
def test_walk_command_returns_footsteps_or_a_typed_error(steps, length, width, turn):
    try:
        left, right, out = walk_command(steps, length, width, turn)
    except InvalidInput as e:
        assert any(name in str(e) for name in ("steps", "length", "width", "turn")), str(e)
        return
    assert isinstance(steps, int) and steps >= 1 and len(out) == steps
    assert all(isinstance(s, Footstep) for s in out) and isinstance(left, SolePose) and isinstance(right, SolePose)


@given(value=ANY, lo=st.floats(-10, 10), width=st.floats(0, 10), lo_open=st.booleans())
def test_real_accepts_exactly_the_finite_numbers_in_range(value, lo, width, lo_open):
    hi = lo + width
    ok = _is_real(value) and (value > lo if lo_open else value >= lo) and value <= hi
    if ok:
        assert arg.real("x", value, lo, hi, lo_open=lo_open) == float(value)
    else:
        with pytest.raises(InvalidInput, match=r"^x = "):
            arg.real("x", value, lo, hi, lo_open=lo_open)


@given(value=ANY)
def test_sim_model_gains_are_numbers_in_the_register_range(value):
    from poppy_ctrl.sim.model import default_model

    if _is_real(value) and 1 <= value <= 254:
        return  # valid: building a model per example is the other tests' job
    with pytest.raises(InvalidInput, match="p_gain"):
        default_model(p_gain=value)


@given(name=st.one_of(st.text(max_size=8), st.none(), st.integers()))
def test_unknown_names_are_unknown_name_errors_listing_the_choices(sm, stand, name):
    from poppy_ctrl.sim.robustness import DIRECTIONS, largest_push
    from poppy_ctrl.viewer.trajectory import read_trajectory

    if name in DIRECTIONS:
        return
    with pytest.raises(UnknownName, match="forward") as e:
        largest_push(sm, stand, direction=name)
    assert sorted(e.value.choices) == sorted(DIRECTIONS)
    if name is not None and name not in ("rad", "deg"):  # None: the file's own units
        with pytest.raises(UnknownName, match="rad"):
            read_trajectory("walk.csv", units=name)


@given(t=ANY, fx=ANY, duration=ANY)
def test_push_is_built_or_refused_naming_the_field(t, fx, duration):
    from poppy_ctrl.sim.replay import Push

    ok = _is_real(t) and t >= 0 and _is_real(fx) and _is_real(duration) and duration > 0
    if ok:
        assert Push(t, fx, 0.0, duration).duration == duration
    else:
        with pytest.raises(InvalidInput, match=r"push|Push"):
            Push(t, fx, 0.0, duration)


# ------------------------------------------------------------------------------- the tracebacks
class _FakeDaqp:
    """daqp.solve returning a chosen exit flag (and x = 0)."""

    def __init__(self, flag: int):
        self.flag = flag

    def solve(self, H, f, A, bupper, blower, sense, **settings):
        return np.zeros(len(f)), 0.0, self.flag, {"iterations": 1}


@pytest.mark.parametrize("flag, status", [(4, "unknown exitflag 4"), (-7, "time limit"), (-8, "unsupported problem"),
                                          (99, "unknown exitflag 99"), (0, "unknown exitflag 0")])  # fmt: skip
def test_every_daqp_exit_flag_but_optimal_is_a_solver_failure(flag, status):
    from poppy_ctrl.exceptions import SolverFailed
    from poppy_ctrl.qp import QPProblem
    from poppy_ctrl.qp.backends import DaqpBackend

    backend = DaqpBackend()
    backend._daqp = _FakeDaqp(flag)  # issue 17: flag 4 was a KeyError in the status table
    problem = QPProblem(P=np.eye(2), q=np.zeros(2), lb=-np.ones(2), ub=np.ones(2))
    with pytest.raises(SolverFailed, match=rf"{status} \(DAQP exitflag {flag}\)") as e:
        backend.solve(problem)
    assert e.value.status == status
    backend._daqp = _FakeDaqp(1)
    assert backend.solve(problem).vendor_status == "optimal"


def test_a_left_footstep_right_of_the_right_foot_is_refused_naming_it():
    from poppy_ctrl.walking.footsteps import support_sequence
    from poppy_ctrl.walking.generator import nominal_posture
    from poppy_ctrl.walking.pelvis_yaw import ClosureSolver, pelvis_yaw_offsets

    robot = WalkGenerator("real").robot
    solver = ClosureSolver(robot, nominal_posture(robot, math.radians(20)))
    left, right = SolePose(0.0, 0.046, 0.0), SolePose(0.0, -0.046, 0.0)
    steps = [Footstep("left", SolePose(0.04, -0.1, 0.0)), Footstep("right", SolePose(0.08, -0.066, 0.0))]
    phases = support_sequence(left, right, steps, TIMING)
    with pytest.raises(InvalidInput, match=r"the left footstep at x = 0.040 m, y = -0.100 m .* right of the right"):
        pelvis_yaw_offsets(solver, phases)
    with pytest.raises(InvalidInput, match="left sole left of the right one"):
        solver.closure_yaw(-0.06)


def test_a_scene_beyond_float32_reach_is_refused_not_an_overflow():
    from poppy_ctrl.viewer.commands import MAX_EXTENT, scene_commands
    from poppy_ctrl.viewer.scene import Scene, Solid

    far = np.tile(np.eye(4), (2, 1, 1))
    far[:, 1, 3] = 1e300  # view --offset 1e300
    scene = Scene("far", np.array([0.0, 0.1]), ground=True)
    scene.solids.append(Solid("box", "box", (0.1, 0.1, 0.1), (1.0, 0.0, 0.0, 1.0), far))
    with pytest.raises(
        InvalidInput, match=rf"reaches 1e\+300 m from the origin; the viewer draws within {MAX_EXTENT:g} m"
    ):
        scene_commands(scene)
