"""poppy_ctrl.walking.gains: the recommended servo gains, their form, and a walk they keep up in MuJoCo."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from poppy_ctrl.exceptions import UnknownName
from poppy_ctrl.robot_io.interface import MotorGains
from poppy_ctrl.scenarios.walk import load_walk_scenario
from poppy_ctrl.sim.model import default_model
from poppy_ctrl.sim.robustness import DIRECTIONS, verdict
from poppy_ctrl.sim.walk_csv import planned_walk
from poppy_ctrl.walking.checked import checked_walk
from poppy_ctrl.walking.gains import recommended_gains
from poppy_ctrl.walking.stabilizer import StabilizerGains

ROOT = Path(__file__).resolve().parents[1]
WALK = "walk_in_place_real"  # passes target A at the recommended gains under m1 and m6 (benchmark)


@pytest.mark.parametrize("model", ["paper", "real"])
def test_every_joint_of_the_model_gets_integer_registers(model):
    g = recommended_gains(model)
    assert set(g) == set(default_model(model).joint_names)
    assert all(isinstance(v, MotorGains) and isinstance(v.p, int) for v in g.values())


def test_unknown_model_is_refused():
    with pytest.raises(UnknownName, match="toy"):
        recommended_gains("toy")


def test_no_vendor_library_is_imported():
    code = "import sys, poppy_ctrl.walking.gains; print(sorted({'mujoco', 'pypot'} & set(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]", out


@pytest.fixture(scope="module")
def walk():
    sc = load_walk_scenario(ROOT / "tasks" / f"{WALK}.toml")
    cw = checked_walk(sc.spec)
    return sc.spec.model, planned_walk(cw.trajectory, cw.walk.robot)


@pytest.mark.slow
@pytest.mark.parametrize("servo", ["m1", "m6"])
def test_recommended_gains_keep_the_walk_up_and_take_5_n_pushes(walk, servo):
    model, w = walk
    sm = default_model(model, servo_model=servo, gains=recommended_gains(model))
    v = verdict(sm, w, closed_loop=StabilizerGains(), model=model, directions=DIRECTIONS)
    assert v.passed, f"{servo}: {v}"


def test_poppy_humanoids_stand_settings_drop_the_walk_the_recommended_gains_keep(walk):
    model, w = walk
    stand = MotorGains(p=32, i=4, torque_limit=0.7)
    up = verdict(default_model(model, gains=recommended_gains(model)), w, closed_loop=StabilizerGains(),
                 model=model, directions=())  # fmt: skip
    acting = StabilizerGains(cancel_integral=False)  # the firmware's integral left acting
    down = verdict(default_model(model, gains=stand), w, closed_loop=acting, model=model, directions=())
    assert up.up and not down.up, (up, down)
    # the shipped loop cancels the I register (and, the servos then P 32 ones, scales its DCM gain): it stays up
    kept = verdict(default_model(model, gains=stand), w, closed_loop=StabilizerGains(), model=model, directions=())
    assert kept.up, kept
