"""The tracker's compiled Gauss-Newton iteration (tick_function) against Pinocchio's, and the compile cache.

Every output of the one-call iteration (the normal equations H and g, the step, the next configuration, the
"inside" flag) is compared with the tracker's Pinocchio iteration on random configurations and targets, for
both models, evaluated both ways (the compiled library and CasADi's virtual machine). The cache tests run
:func:`poppy_ctrl.codegen.compiled` on a small function in a private cache folder.
"""

from __future__ import annotations

import dataclasses
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import casadi as ca
import numpy as np
import pinocchio as pin
import pytest

from poppy_ctrl import codegen
from poppy_ctrl.exceptions import InvalidInput, ModelLoadError
from poppy_ctrl.kinematics.robot import RobotModel
from poppy_ctrl.walking import tick_function
from poppy_ctrl.walking.generator import nominal_posture
from poppy_ctrl.walking.tracker import TickTargets, WholeBodyTracker

H_AGREE = 1e-9  # relative to max |H| (entries up to ~1e6: the sole weights)
G_AGREE = 1e-9  # relative to max |g|
STEP_AGREE = 1e-7  # [m or rad] the steps, through a system of condition ~1e8 (weights 1e6 against 1e-2)
Q_AGREE = 1e-7  # [m, rad or quaternion unit]
# scripts/bootstrap.sh installs gcc; without a compiler only the virtual machine's evaluation can be tested.
needs_compiler = pytest.mark.skipif(shutil.which(os.environ.get("CC") or "cc") is None, reason="no C compiler")


def _tracker(model: str, compiled: bool, monkeypatch) -> WholeBodyTracker:
    monkeypatch.setenv("POPPY_CTRL_CODEGEN", "1" if compiled else "0")
    robot = RobotModel.default("lumped", floating=True, model=model)
    return WholeBodyTracker(robot, 0.02, nominal_posture(robot, math.radians(20)))


def _random_tick(tracker: WholeBodyTracker, rng):
    """A configuration near the posture and targets near its own placements (some soles swinging)."""
    robot = tracker.robot
    q = robot.neutral()
    q[:3] = rng.normal(0, 0.05, 3)
    q[3:7] = pin.Quaternion(pin.utils.rpyToMatrix(*rng.normal(0, 0.1, 3))).coeffs()
    q[7:] = tracker.posture_ref + rng.normal(0, 0.05, len(q) - 7)
    d = robot.model.createData()
    pin.framesForwardKinematics(robot.model, d, q)

    def near(frame):
        M = d.oMf[robot.frame_id(frame)]
        return (M * pin.exp6(rng.normal(0, 0.005, 6))).homogeneous

    com = pin.centerOfMass(robot.model, d, q) + rng.normal(0, 0.005, 3)
    targets = TickTargets(
        near("l_sole"),
        near("r_sole"),
        (bool(rng.integers(2)), bool(rng.integers(2))),
        com,
        near("pelvis")[:3, :3],
        tracker.posture_ref + rng.normal(0, 0.02, len(q) - 7) if rng.integers(2) else None,
    )
    return q, targets


@pytest.mark.parametrize("compiled", [pytest.param(True, marks=needs_compiler), False])
@pytest.mark.parametrize("model", ["paper", "real"])
def test_every_output_is_pinocchios(model, compiled, monkeypatch):
    tracker = _tracker(model, compiled, monkeypatch)
    assert codegen.last_outcome("poppy_tracker_step").startswith("compiled" if compiled else "virtual machine")
    rng = np.random.default_rng(7)
    nj = len(tracker.jq)
    seen_inside = seen_outside = 0
    for _ in range(40):
        q, targets = _random_tick(tracker, rng)
        tracker.set_targets(targets)
        wide = rng.integers(2)  # the box: the joint limits (wide), or one tick of motor speed around q
        lo = tracker.lower if wide else np.maximum(tracker.lower, q[7:] - tracker._step_max)
        hi = tracker.upper if wide else np.minimum(tracker.upper, q[7:] + tracker._step_max)
        tracker._pv["lo"][:], tracker._pv["hi"][:] = lo, hi
        tracker._tick_q[:] = q
        tracker._tick_eval()
        q_next, dq, inside, H, g = (x.copy() for x in tracker._tick_out)
        q_ref, dq_ref = tracker._iteration_pinocchio(q, lo, hi)  # leaves its H and g in tracker._H, _g
        assert np.abs(H - tracker._H).max() <= H_AGREE * np.abs(tracker._H).max()
        assert np.abs(g - tracker._g).max() <= G_AGREE * np.abs(tracker._g).max()
        unconstrained = -np.linalg.solve(tracker._H, tracker._g)
        assert np.abs(dq - unconstrained).max() < STEP_AGREE
        box_ok = np.all(unconstrained[6:] >= np.minimum(lo - q[7:], 0) - 1e-12) and np.all(
            unconstrained[6:] <= np.maximum(hi - q[7:], 0) + 1e-12
        )
        assert inside[0] == float(box_ok), "inside: the unconstrained step keeps the joints in the box"
        if inside[0]:
            seen_inside += 1
            assert np.abs(dq - dq_ref).max() < STEP_AGREE
            assert np.abs(q_next - q_ref).max() < Q_AGREE
            assert np.all(q_next[7:] >= lo) and np.all(q_next[7:] <= hi)
            assert abs(np.linalg.norm(q_next[3:7]) - 1.0) < 1e-14
        else:
            seen_outside += 1
        assert len(lo) == nj
    assert seen_inside >= 5 and seen_outside >= 5, (seen_inside, seen_outside)


def _inside(tracker, q, targets, lo=-10.0, hi=10.0, unweighted=()) -> float:
    """The flag for one tick, in a box wide open by default, with some rows' weights set to zero."""
    tracker.set_targets(targets)
    tracker._pv["lo"][:], tracker._pv["hi"][:] = lo, hi
    tracker._pv["sw"][list(unweighted)] = 0.0
    tracker._tick_q[:] = q
    tracker._tick_eval()
    return float(tracker._tick_out[2][0])


@pytest.mark.parametrize(("angle", "inside"), [(math.pi - 1e-4, 0.0), (math.pi - 2e-3, 1.0), (1.0, 1.0)])
def test_an_orientation_error_near_pi_is_left_to_pinocchio(monkeypatch, angle, inside):
    """The left sole's target turned by ``angle``, its orientation rows unweighted (so the step stays in the
    box): only the near-pi guard can clear the flag (log3 loses its axis at pi)."""
    tracker = _tracker("paper", True, monkeypatch)
    q, targets = _random_tick(tracker, np.random.default_rng(1))
    d = tracker.robot.model.createData()
    pin.framesForwardKinematics(tracker.robot.model, d, q)
    turned = d.oMf[tracker.robot.frame_id("l_sole")].homogeneous.copy()
    turned[:3, :3] = turned[:3, :3] @ pin.exp3(angle * np.array([0.6, 0.0, 0.8]))
    tk = TickTargets(turned, targets.right_sole, targets.contact, targets.com, targets.pelvis_rotation)
    assert _inside(tracker, q, tk, unweighted=(3, 4, 5)) == inside
    if inside:  # and then it is right: its rows and residual of that sole (weighted again) are Pinocchio's
        assert _inside(tracker, q, tk, lo=tracker.lower, hi=tracker.upper) in (0.0, 1.0)
        H, g = tracker._tick_out[3].copy(), tracker._tick_out[4].copy()
        tracker._iteration_pinocchio(q, tracker.lower, tracker.upper)
        assert np.abs(H - tracker._H).max() <= H_AGREE * np.abs(tracker._H).max()
        assert np.abs(g - tracker._g).max() <= G_AGREE * np.abs(tracker._g).max()


def test_a_nan_is_left_to_pinocchio(monkeypatch):
    tracker = _tracker("paper", True, monkeypatch)
    q, targets = _random_tick(tracker, np.random.default_rng(1))
    assert _inside(tracker, q, targets) == 1.0
    assert _inside(tracker, np.where(np.arange(len(q)) == 9, np.nan, q), targets) == 0.0


def test_the_near_pi_tick_is_tracked_as_the_generic_path_does(monkeypatch):
    """The fallback end to end: a sole target turned by ~pi; the step equals the generic IK path's."""
    tracker = _tracker("real", True, monkeypatch)
    generic = WholeBodyTracker(tracker.robot, 0.02, tracker.posture_ref, fast=False)
    q, targets = _random_tick(tracker, np.random.default_rng(2))
    flipped = targets.left_sole.copy()
    flipped[:3, :3] = flipped[:3, :3] @ pin.utils.rpyToMatrix(0.0, 0.0, math.pi - 1e-4)
    tk = TickTargets(flipped, targets.right_sole, targets.contact, targets.com, targets.pelvis_rotation)
    assert np.abs(tracker.step(q, tk) - generic.step(q, tk)).max() < 1e-6


def test_track_is_step_after_step_and_names_a_bad_tick(monkeypatch):
    tracker = _tracker("real", True, monkeypatch)
    rng = np.random.default_rng(3)
    q0, _ = _random_tick(tracker, rng)
    ticks = [_random_tick(tracker, rng)[1] for _ in range(12)]
    q, stepped = q0, []
    for tk in ticks:
        q = tracker.step(q, tk)
        stepped.append(q)
    assert np.array_equal(tracker.track(q0, ticks), np.array(stepped))
    assert tracker.track(q0, []).shape == (0, len(q0))
    bad = list(ticks)
    bad[5] = TickTargets(ticks[5].left_sole, ticks[5].right_sole, (True, True), ticks[5].com, 2 * np.eye(3))
    with pytest.raises(InvalidInput, match=r"^tick 5: OrientationTask\(pelvis\) target .* is not a rotation"):
        tracker.track(q0, bad)
    bad[5] = TickTargets(ticks[5].left_sole, ticks[5].right_sole, (True, True), [0.0, np.inf, 0.2],
                         ticks[5].pelvis_rotation)  # fmt: skip
    with pytest.raises(InvalidInput, match=r"^tick 5: ComTask target .* contains NaN or inf"):
        tracker.track(q0, bad)


# ------------------------------------------------------------------ the compile cache
def _small():
    x = ca.SX.sym("x", 3)
    return ca.Function("poppy_test_small", [x], [ca.sin(x) * ca.sumsqr(x)])


def _key(tag: str) -> str:
    return f"{tag} {os.getpid()}"


@needs_compiler
def test_a_cached_library_is_loaded_without_building(tmp_path, monkeypatch):
    monkeypatch.setenv("POPPY_CTRL_CACHE", str(tmp_path))
    monkeypatch.setenv("POPPY_CTRL_CODEGEN", "1")
    key = _key("cached")
    f = codegen.compiled("poppy_test_small", key, _small)
    assert codegen.last_outcome("poppy_test_small").startswith(f"compiled: {tmp_path}")
    libraries = list(tmp_path.glob("poppy_test_small_*.so"))
    assert len(libraries) == 1 and not list(tmp_path.glob(".*tmp")), "one library, no temporary file left"
    x = np.array([0.3, -1.2, 2.0])
    assert np.allclose(np.asarray(f(x)).ravel(), np.sin(x) * (x @ x), rtol=0, atol=1e-14)

    def must_not_build():
        raise AssertionError("built again although the library is cached")

    # Another process: nothing in memory, the library on disk.
    code = (
        "import sys, numpy as np; from poppy_ctrl import codegen\n"
        "def no(): raise AssertionError('built again')\n"
        f"f = codegen.compiled('poppy_test_small', {key!r}, no)\n"
        "print(codegen.last_outcome('poppy_test_small')); print(float(f(np.ones(3))[0]))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, env=os.environ)
    outcome, value = out.stdout.splitlines()
    assert outcome == f"compiled: {libraries[0]}"
    assert abs(float(value) - 3 * math.sin(1.0)) < 1e-14
    assert codegen.compiled("poppy_test_small", key, must_not_build) is f  # and in memory
    monkeypatch.setenv("POPPY_CTRL_CODEGEN", "0")
    codegen.compiled("poppy_test_small", key, _small)
    assert codegen.last_outcome("poppy_test_small") == "virtual machine: POPPY_CTRL_CODEGEN=0"
    monkeypatch.setenv("POPPY_CTRL_CODEGEN", "1")
    codegen.compiled("poppy_test_small", key, must_not_build)
    assert codegen.last_outcome("poppy_test_small") == f"compiled: {libraries[0]}", "the outcome of this call"


@pytest.mark.parametrize("how", ["no compiler", "failing compiler", "unwritable cache"])
def test_without_a_working_compiler_the_virtual_machine_serves(tmp_path, monkeypatch, how):
    monkeypatch.setenv("POPPY_CTRL_CODEGEN", "1")
    monkeypatch.setenv("POPPY_CTRL_CACHE", str(tmp_path / "cache"))
    if how == "no compiler":
        monkeypatch.setenv("CC", "no-such-compiler-here")
    elif how == "failing compiler":
        monkeypatch.setenv("CC", "false")
    else:
        (tmp_path / "cache").write_text("a file where the folder should be")
    f = codegen.compiled("poppy_test_small", _key(how), _small)
    outcome = codegen.last_outcome("poppy_test_small")
    assert outcome.startswith("virtual machine: "), outcome
    assert {"no compiler": "no-such-compiler-here", "failing compiler": "false failed", "unwritable cache": "Error"}[
        how
    ] in outcome
    x = np.array([0.1, 0.2, -0.7])
    assert np.allclose(np.asarray(f(x)).ravel(), np.sin(x) * (x @ x), rtol=0, atol=1e-15)
    assert not list(tmp_path.rglob("*.so"))


def _damaged_cache(tmp_path, monkeypatch, key: str) -> Path:
    """A cache in ``tmp_path`` whose compiled ``poppy_test_small`` for ``key`` was replaced by garbage, seen by
    a process that has not loaded it yet; returns the library's path."""
    monkeypatch.setenv("POPPY_CTRL_CACHE", str(tmp_path))
    monkeypatch.setenv("POPPY_CTRL_CODEGEN", "1")
    codegen.compiled("poppy_test_small", key, _small)
    (library,) = tmp_path.glob("poppy_test_small_*.so")
    library.unlink()  # a new file (the loaded one stays mapped in this process)
    library.write_bytes(b"not a shared library")
    codegen._loaded.clear()  # a new process, as far as the memory goes
    return library


@needs_compiler
def test_a_damaged_library_in_the_cache_is_built_again(tmp_path, monkeypatch):
    key = _key("damaged")
    library = _damaged_cache(tmp_path, monkeypatch, key)
    f = codegen.compiled("poppy_test_small", key, _small)
    assert codegen.last_outcome("poppy_test_small") == f"compiled: {library}"
    assert library.read_bytes().startswith(b"\x7fELF")
    assert abs(float(f(np.ones(3))[0]) - 3 * math.sin(1.0)) < 1e-14


@needs_compiler
def test_a_damaged_library_another_process_removes_first_is_still_built_again(tmp_path, monkeypatch):
    # Two processes find the same damaged library; the other one deletes it between our load and our unlink.
    key = _key("raced")
    library = _damaged_cache(tmp_path, monkeypatch, key)
    external = codegen.ca.external
    calls = []

    def load_then_lose_the_race(name, path):
        calls.append(path)
        if len(calls) == 1:
            Path(path).unlink()  # the other process got there first
            raise RuntimeError("not a shared library")
        return external(name, path)

    monkeypatch.setattr(codegen.ca, "external", load_then_lose_the_race)
    f = codegen.compiled("poppy_test_small", key, _small)
    assert codegen.last_outcome("poppy_test_small") == f"compiled: {library}"
    assert len(calls) == 2
    assert abs(float(f(np.ones(3))[0]) - 3 * math.sin(1.0)) < 1e-14


def _pose_with(T: np.ndarray, rows, value) -> np.ndarray:
    out = T.copy()
    out[rows] = value
    return out


@pytest.mark.parametrize(
    ("field", "bad", "message"),
    [
        ("left_sole", lambda tk: _pose_with(tk.left_sole, (3, 0), 0.5), r"FramePoseTask\(l_sole\) target last row"),
        ("left_sole", lambda tk: _pose_with(tk.left_sole, (1, 3), np.nan), r"FramePoseTask\(l_sole\) .* NaN or inf"),
        ("left_sole", lambda tk: tk.left_sole[:3], r"FramePoseTask\(l_sole\) target has shape \(3, 4\)"),
        ("right_sole", lambda tk: _pose_with(tk.right_sole, (0, 0), 2.0), r"FramePoseTask\(r_sole\) target rotation"),
        ("posture", lambda tk: np.full(11, np.nan), r"PostureTask target = .* contains NaN or inf"),
        ("posture", lambda tk: np.zeros(3), r"PostureTask target has shape \(3,\)"),
    ],
)
@pytest.mark.parametrize("first_bad", [6, 0])  # one bad tick, or every tick bad (the stack has their shape)
def test_track_checks_every_target_of_every_tick(monkeypatch, field, bad, message, first_bad):
    """The walk's targets are checked at once (stacked), not one tick at a time: each check must still refuse
    the first tick that breaks it, with the one-tick check's message."""
    tracker = _tracker("real", True, monkeypatch)
    rng = np.random.default_rng(4)
    q0, _ = _random_tick(tracker, rng)
    ticks = [_random_tick(tracker, rng)[1] for _ in range(8)]
    ticks[first_bad:] = [dataclasses.replace(tk, **{field: bad(tk)}) for tk in ticks[first_bad:]]
    with pytest.raises(InvalidInput, match=f"^tick {first_bad}: {message}"):
        tracker.track(q0, ticks)


def test_the_step_function_refuses_a_model_it_cannot_build(monkeypatch):
    fixed = RobotModel.default("lumped", floating=False)
    with pytest.raises(ModelLoadError, match=r"expected a free-flyer root and 5 revolute joints \(nq = nv \+ 1\)"):
        tick_function.build_tick_function(fixed.model, [0, 0], 0, np.ones(5), 1e-6)
    below = pin.Model()  # a free flyer, but under a revolute joint
    hinge = below.addJoint(0, pin.JointModelRX(), pin.SE3.Identity(), "hinge")
    below.addJoint(hinge, pin.JointModelFreeFlyer(), pin.SE3.Identity(), "root")
    with pytest.raises(ModelLoadError, match="needs one free-flyer root with every joint below it"):
        tick_function.build_tick_function(below, [0, 0], 0, np.ones(1), 1e-6)
    m = pin.Model()
    root = m.addJoint(0, pin.JointModelFreeFlyer(), pin.SE3.Identity(), "root")
    m.addJoint(root, pin.JointModelPX(), pin.SE3.Identity(), "slider")
    with pytest.raises(ModelLoadError, match='joint "slider" has type JointModelPX'):
        tick_function.build_tick_function(m, [0, 0], 0, np.ones(1), 1e-6)
    floating = RobotModel.default("lumped", floating=True)
    with pytest.raises(ModelLoadError, match="expected a free-flyer root and 11 revolute joints"):
        tick_function.build_tick_function(floating.model, [0, 0], 0, np.ones(3), 1e-6)


def test_the_box_step_refuses_a_model_without_a_free_flyer_root():
    from poppy_ctrl.codegen import whole_body

    fixed = RobotModel.default("lumped", floating=False)
    with pytest.raises(ModelLoadError, match=r"expected a free-flyer root and revolute joints \(nq = nv \+ 1\)"):
        whole_body.build_box_step_function(fixed.model)


def test_a_build_of_another_name_is_refused(tmp_path, monkeypatch):
    monkeypatch.setenv("POPPY_CTRL_CACHE", str(tmp_path))
    monkeypatch.setenv("POPPY_CTRL_CODEGEN", "1")
    with pytest.raises(ValueError, match="build\\(\\) made 'poppy_test_small', not 'poppy_other'"):
        codegen.compiled("poppy_other", _key("other"), _small)
