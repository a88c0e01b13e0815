"""Walk commands that combine forward, lateral and turning motion (arcs, diagonals, turns on the spot, backward),
on both models: every independent check passes; the loader refuses combinations outside the advertised ranges
naming the limit; ``--model`` re-derives the stance; the summary's signed displacement and turn."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from poppy_ctrl.cli.walk import walk_displacement
from poppy_ctrl.exceptions import InvalidInput
from poppy_ctrl.model import params as P
from poppy_ctrl.scenarios.kinds import TaskFileError
from poppy_ctrl.scenarios.walk import load_walk_scenario
from poppy_ctrl.walking.checked import checked_walk
from poppy_ctrl.walking.generator import WalkGenerator
from poppy_ctrl.walking.pelvis_yaw import ClosureSolver, TurningClosure

ROOT = Path(__file__).resolve().parents[1]
TURN_TOL = 1e-6  # [deg] the total turn is (steps - 1) * turn_deg
CLOSE_TOL = 1e-9  # [m] the last stand's feet at the command's width
FIT_TOL = 0.2e-3  # [m] a fitted turning double support closes with its spare reach within this of 0.5 mm
GENERATORS: dict[str, WalkGenerator] = {}

COMBINATIONS = [  # (name, length [m], turn_deg, lateral [m per pair])
    ("arc_left", 0.04, 10.0, 0.0),
    ("arc_right_backward", -0.04, -10.0, 0.0),
    ("turn_right_on_the_spot", 0.0, -10.0, 0.0),
    ("diagonal_back_right", -0.04, 0.0, -0.01),
    ("arc_with_side_step", 0.04, 10.0, 0.01),
    ("arc_left_at_the_turn_range_end", 0.04, 12.0, 0.01),  # the schema's turn_deg range: -12 .. 12
    ("arc_right_backward_at_the_turn_range_end", -0.04, -12.0, -0.01),
]


def _scenario(tmp_path: Path, body: str, name: str = "s.toml") -> Path:
    p = tmp_path / name
    p.write_text('kind = "walk"\nschema = 1\nname = "t"\n' + body)
    return p


def _walk(tmp_path, model: str, length: float, turn: float, lateral: float, steps: int = 6):
    body = f'model = "{model}"\n[walk]\nsteps = {steps}\nlength = {length}\nturn_deg = {turn}\nlateral = {lateral}\n'
    sc = load_walk_scenario(_scenario(tmp_path, body))
    gen = GENERATORS.setdefault(model, WalkGenerator(model))
    return sc, checked_walk(sc.spec, "qp", gen)


@pytest.mark.parametrize("model", P.MODELS)
@pytest.mark.parametrize(("name", "length", "turn", "lateral"), COMBINATIONS, ids=[c[0] for c in COMBINATIONS])
def test_combined_walks_pass_every_check(tmp_path, model, name, length, turn, lateral):
    _, res = _walk(tmp_path, model, length, turn, lateral)
    assert res.report.passed, [c.message() for c in res.report.failed]
    d = walk_displacement(res.walk.phases)
    assert d["turn_deg"] == pytest.approx(5 * turn, abs=TURN_TOL), "6 steps: the walk frame turns 5 times"
    if length:
        assert math.copysign(1.0, d["distance_x_m"]) == math.copysign(1.0, length), "the signed distance"
    end = res.walk.phases[-1]
    assert abs(math.remainder(end.left.yaw - end.right.yaw, 2 * math.pi)) < 1e-12, "the last stand: parallel feet"
    if not lateral:
        n = np.array([-math.sin(end.left.yaw), math.cos(end.left.yaw)])
        width = n @ [end.left.x - end.right.x, end.left.y - end.right.y]
        assert width == pytest.approx(2 * P.GEOMETRIES[model].sole_lateral, abs=CLOSE_TOL), "closes at its width"


@pytest.mark.parametrize("model", P.MODELS)
def test_an_arc_s_turning_double_supports_are_fitted_to_close(tmp_path, model):
    """Every turning double support of the fitted footsteps closes with a level pelvis (excess < 0) where the
    CoM plan puts the pelvis; the command's unfitted footsteps do not (the bug: a ZMP refusal)."""
    sc, res = _walk(tmp_path, model, 0.04, 10.0, 0.0)
    gen = GENERATORS[model]
    from poppy_ctrl.walking.generator import _pelvis_forward, nominal_posture

    closure = TurningClosure(ClosureSolver(gen.robot, nominal_posture(gen.robot, sc.spec.knee)))
    w = res.walk
    worst = -math.inf
    for ph in w.phases:
        if ph.kind != "double" or abs(ph.left.yaw - ph.right.yaw) < 1e-9:
            continue
        idx = np.flatnonzero((w.t >= ph.t0) & (w.t <= ph.t1))
        for u in _pelvis_forward(closure, ph, w.com_plan[idx, :2]):
            worst = max(worst, closure.excess(ph.left, ph.right, float(u)))
    assert worst < 0 and worst == pytest.approx(-0.5e-3, abs=FIT_TOL), worst
    unfitted = load_walk_scenario(_scenario(tmp_path, f'model = "{model}"\n[walk]\nsteps = 6\nlength = 0.04\n'
                                            "turn_deg = 10\n", "u.toml")).spec  # fmt: skip
    assert unfitted.fit_turns
    moved = [
        math.hypot(a.pose.x - b.pose.x, a.pose.y - b.pose.y) for a, b in zip(unfitted.steps, w.spec.steps, strict=True)
    ]
    assert max(moved) > 1e-3, "the command's footsteps were moved to close the legs"


@pytest.mark.parametrize(
    ("body", "needle"),
    [
        ("[walk]\nsteps = 4\nturn_deg = 12.5\n", '"walk.turn_deg" = 12.5 is outside the allowed range [-12.0, 12.0]'),
        ("[walk]\nsteps = 4\nlength = 0.06\nturn_deg = 5\n", "at most 0.04 m forward or backward"),
        ("[walk]\nsteps = 4\nlength = -0.06\nlateral = 0.01\n", "at most 0.04 m forward or backward"),
        ('model = "real"\n[walk]\nsteps = 4\nlateral = 0.015\n', "[-0.011, 0.011]"),
        ("[walk]\nsteps = 4\nlateral = 0.025\n", "[-0.02, 0.02]"),
        ('model = "real"\n[walk]\nsteps = 4\n[motion]\ncom_height = 0.45\n', "[0.515, 0.528]"),
        ("[walk]\nsteps = 4\n[motion]\ncom_height = 0.52\nknee_deg = 20.0\n", "give one of them"),
    ],
)
def test_combinations_outside_the_ranges_are_refused_naming_the_limit(tmp_path, body, needle):
    with pytest.raises(TaskFileError) as e:
        load_walk_scenario(_scenario(tmp_path, body))
    assert needle in str(e.value)


def test_explicit_footsteps_refuse_another_model(tmp_path):
    p = _scenario(tmp_path, '[[footsteps]]\nside = "left"\nx = 0.02\ny = 0.071\n')
    assert load_walk_scenario(p).spec.model == "paper" and not load_walk_scenario(p).spec.fit_turns
    with pytest.raises(TaskFileError, match='world positions for the file\'s model "paper"'):
        load_walk_scenario(p, model="real")


def test_model_override_rederives_the_stance():
    real = load_walk_scenario(ROOT / "tasks" / "walk_forward_paper.toml", model="real").spec
    assert real.model == "real"
    assert real.left.y - real.right.y == pytest.approx(2 * P.GEOMETRIES["real"].sole_lateral)
    assert all(abs(abs(s.pose.y) - P.GEOMETRIES["real"].sole_lateral) < 1e-12 for s in real.steps)


def test_walk_model_override_on_the_command_line(tmp_path, cli):
    out = tmp_path / "w.csv"
    r = cli(["walk", str(ROOT / "tasks" / "walk_in_place_real.toml"), "--out", str(out), "--model", "paper"], cwd=ROOT)
    assert r.returncode == 0, r.stderr
    assert "(paper, qp)" in r.stdout and "x +0.000 m, y +0.000 m, turn +0.0 deg" in r.stdout
    assert out.exists()


def test_com_height_sets_the_stance_knee_and_is_refused_beyond_the_legs():
    gen = GENERATORS.setdefault("paper", WalkGenerator("paper"))
    z = 0.52
    knee = gen.knee_for_height(z)
    assert gen.stance_com_height(knee) == pytest.approx(z, abs=1e-9)
    with pytest.raises(InvalidInput, match=r"com_height = 0\.600 m: the paper model's stance reaches"):
        gen.knee_for_height(0.6)


def test_the_displacement_is_signed_in_the_start_frame(tmp_path):
    sc = load_walk_scenario(_scenario(tmp_path, "[walk]\nsteps = 8\nlength = -0.06\n"))
    from poppy_ctrl.walking.footsteps import support_sequence

    d = walk_displacement(support_sequence(sc.spec.left, sc.spec.right, list(sc.spec.steps), sc.spec.timing))
    assert d["distance_x_m"] == pytest.approx(-0.42) and d["distance_y_m"] == pytest.approx(0.0, abs=1e-12)
    assert d["turn_deg"] == 0.0
