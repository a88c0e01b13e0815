"""The servo gains the simulation results justify for walking, per joint: firmware P/I/D registers and torque limit.

``recommended_gains(model)`` is what ``poppy-ctrl play`` and a walk's ``.start.json`` write to the motors
before a walk (pypot: ``motor.pid = (P / 8, I * 1000 / 2048, D * 4 / 1000)``, ``motor.torque_limit = 100 x``).

Where the numbers come from (``experiments/closed_loop_benchmark.py``, table "Verdict at the recommended
gains"; README "Physics" has the table and its command): with these gains every shipped walk is run closed
loop on the estimated state (encoders only) under both servo models (BAM m1 and m6), unpushed and pushed
with 5 N for 0.1 s at mid single support in four directions. P 48 (pypot Kp 6) on every leg and torso motor
is the issue's target A setting; below it the stance's linearised growth rate turns positive under m1 at
P 34-40 (the ankle-knee sagittal mode; ``poppy_ctrl.sim.stability``), and 48 keeps a margin over it. I = D = 0
(pypot's defaults; the I register winds up against the 20 ms goal updates), full torque (the 70 % limit of
poppy-humanoid's stand leaves the knees saturated in single support). The per-row outcome, the walks that
still fall and why, is in the benchmark's output, not restated here.
"""

from __future__ import annotations

from poppy_ctrl.exceptions import UnknownName
from poppy_ctrl.model import params as P
from poppy_ctrl.robot_io.interface import MotorGains

MODELS = ("paper", "real")
# Per joint kind (the URDF joint name without its side prefix): P, I, D registers and the torque limit.
_TABLE = {
    "hip_x": MotorGains(p=48),
    "hip_z": MotorGains(p=48),
    "hip_y": MotorGains(p=48),
    "knee_y": MotorGains(p=48),
    "ankle_y": MotorGains(p=48),
    P.TORSO_JOINT: MotorGains(p=48),
}


def recommended_gains(model: str = "paper") -> dict[str, MotorGains]:
    """Joint name -> :class:`MotorGains` for every leg joint and the torso roll ``abs_x`` of ``model``."""
    if model not in MODELS:
        raise UnknownName("model", model, MODELS)
    out = {}
    for side in ("left", "right"):
        for j in P.leg_joint_names(side):
            kind = j.split("_", 1)[1]
            out[j] = _TABLE[kind]
    out[P.TORSO_JOINT] = _TABLE[P.TORSO_JOINT]
    return out
