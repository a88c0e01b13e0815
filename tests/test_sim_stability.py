"""The stance's linearised growth rate (poppy_ctrl.sim.stability): the ankle-knee mode of the issue at P 32."""

from __future__ import annotations

import pytest

from poppy_ctrl.robot_io.interface import MotorGains
from poppy_ctrl.sim.model import default_model
from poppy_ctrl.sim.scenarios import synthesize
from poppy_ctrl.sim.stability import GROWTH_TOL, stance_growth_rate

UNSTABLE_MIN = 0.5  # [1/s] the paper stand's mode at P 32 under m1 grows at least this fast (measured 1.07)
RATIO = 0.78  # knee : ankle of the mode (the 1 : 0.79)
RATIO_TOL = 0.05


def _stability(p: int, servo: str = "m1"):
    sm = default_model("paper", servo_model=servo, gains=MotorGains(p=p))
    return stance_growth_rate(sm, synthesize(sm, "stand", 1.0))


def test_p32_stance_has_the_unstable_ankle_knee_mode():
    st = _stability(32)
    assert st.growth_rate > UNSTABLE_MIN and not st.stable, st
    assert abs(st.mode["l_ankle_y"]) == pytest.approx(1.0, abs=RATIO_TOL)
    assert abs(st.mode["r_ankle_y"]) == pytest.approx(1.0, abs=RATIO_TOL)
    assert abs(st.mode["l_knee_y"]) == pytest.approx(RATIO, abs=RATIO_TOL)
    assert st.mode["l_knee_y"] * st.mode["l_ankle_y"] > 0 and st.mode["l_ankle_y"] * st.mode["r_ankle_y"] > 0


@pytest.mark.parametrize(("p", "servo"), [(40, "m1"), (32, "m6")])
def test_stiffer_servos_make_the_stance_stable(p, servo):
    st = _stability(p, servo)
    assert st.growth_rate <= GROWTH_TOL and st.stable, st
