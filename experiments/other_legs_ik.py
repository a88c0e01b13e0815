"""IK success on legs of other robots: FK-generated reachable targets, every solver with its defaults.

    .venv/bin/python experiments/other_legs_ik.py                 # 1000 targets per leg, ~1 min
    .venv/bin/python experiments/other_legs_ik.py --n 200 --solvers placo

Legs: the hand-written 6-DOF biped leg with ankle roll (``tests/data/leg6_roll.urdf``, torso -> sole), the
3-DOF quadruped leg (``tests/data/quad_leg3.urdf``, body -> fl_foot) and Poppy's leg (pelvis -> l_ankle).
Targets: FK of ``--n`` uniformly random in-limit configurations (seed ``--seed``), so every one is
reachable. Each solve starts from the zero pose (clipped into the limits); every solver's ``solve_batch``
solves all the targets (``qp-general`` is our QP IK's general path, ``compiled=False``). Success: final
distance (Pinocchio's FK) <= 1e-5 m. Limit violations: results outside the joint limits by more than 1e-9 rad
(the tests check every iterate). Prints one table row per (leg, solver): success rate, median and worst final
error, median time per target, violations.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from poppy_ctrl.ik import make_solver
from poppy_ctrl.kinematics.robot import RobotModel

ROOT = Path(__file__).resolve().parent.parent
LEGS = {
    "leg6_roll": (ROOT / "tests" / "data" / "leg6_roll.urdf", "torso", "sole"),
    "quad_leg3": (ROOT / "tests" / "data" / "quad_leg3.urdf", "body", "fl_foot"),
    "poppy": (None, "pelvis", "l_ankle"),
}
SUCCESS_TOL = 1e-5  # [m]
VIOLATION_TOL = 1e-9  # [rad]


def run(leg: str, solver: str, n: int, seed: int) -> dict:
    path, base, tip = LEGS[leg]
    robot = RobotModel.default() if path is None else RobotModel.from_urdf(path)
    chain = robot.chain(base, tip)
    rng = np.random.default_rng(seed)
    targets = np.array([chain.fk(q) for q in chain.random_q(rng, n)])
    ik = make_solver("qp", chain, compiled=False) if solver == "qp-general" else make_solver(solver, chain)
    b = ik.solve_batch(targets)
    errors = np.linalg.norm(np.array([chain.fk(q) for q in b.q]) - targets, axis=1)
    out = np.maximum(chain.lower - b.q, b.q - chain.upper)
    violations = int(np.sum(out.max(axis=1) > VIOLATION_TOL))
    times = b.time_s
    return {
        "leg": leg,
        "solver": solver,
        "n": n,
        "success": float(np.mean(errors <= SUCCESS_TOL)),
        "median_err": float(np.median(errors)),
        "worst_err": float(errors.max()),
        "median_ms": 1e3 * float(np.median(times)),
        "violations": violations,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=1000, help="targets per leg (default 1000)")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--legs", default=",".join(LEGS), help=f"comma-separated, of {list(LEGS)}")
    ap.add_argument(
        "--solvers", default="qp,qp-general,placo", help="comma-separated solver names (default qp,qp-general,placo)"
    )
    args = ap.parse_args(argv)
    print(
        "| leg | solver | targets | success (<= 1e-5 m) | median error [m] | worst error [m] | median time [ms] "
        "| limit violations |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for leg in args.legs.split(","):
        for solver in args.solvers.split(","):
            r = run(leg, solver, args.n, args.seed)
            print(
                f"| {r['leg']} | {r['solver']} | {r['n']} | {100 * r['success']:.1f} % | {r['median_err']:.2e} | "
                f"{r['worst_err']:.2e} | {r['median_ms']:.2f} | {r['violations']} |",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
