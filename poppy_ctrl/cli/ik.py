"""``poppy-ctrl ik``: batch inverse kinematics, one CSV row of targets in -> one CSV row of joint angles out.

Input: a CSV with a header containing ``x,y,z`` (tip targets [m] in the chain's base frame). Output: one
row per target with ``x,y,z``, one column per chain joint (named by the joint, radians), ``converged``
(0/1), ``error_m`` (final tip-to-target distance [m]), ``iterations`` and ``time_s`` (targets solved together
by the solver's ``solve_batch`` share their call's time). The targets are solved by ``solve_batch``. Every input is
validated before any solving, and the output is written atomically at the end, so a bad input or a
failure never leaves an output file behind.
"""

from __future__ import annotations

import argparse
import inspect

from poppy_ctrl.cli.common import add_chain_args, chain_from_args, check_range, parse_vector
from poppy_ctrl.exceptions import InvalidInput, JointLimitViolation

# The solver used without --solver: our QP IK (hard joint limits, restarts, 1e-5 m). The paper's baselines
# stay available as --solver ccd|jacobian (their defaults: the paper's rule, 1 cm or 10,000 iterations).
DEFAULT_SOLVER = "qp"
TARGET_COLUMNS = ("x", "y", "z")


def add_parser(sub) -> None:
    from poppy_ctrl.ik import SOLVERS  # read at run time: every registered solver is a choice

    p = sub.add_parser(
        "ik",
        help="batch inverse kinematics: tip targets (CSV x,y,z) -> joint angles (CSV)",
        description="Solve IK for every row of --targets (header x,y,z; metres, base frame) and write one row "
        "per target to --out: x,y,z, one column per chain joint [rad], converged (0/1), error_m, iterations, "
        "time_s. Without --tol/--max-iter each solver uses its own default (the baselines: the paper's rule, "
        "1 cm or 10,000 iterations).",
    )
    p.add_argument("--targets", required=True, metavar="IN.csv", help="CSV with a header x,y,z [m, base frame]")
    p.add_argument("--out", required=True, metavar="OUT.csv", help="output CSV (written atomically)")
    p.add_argument(
        "--solver",
        default=DEFAULT_SOLVER,
        choices=sorted(SOLVERS),
        help=f"IK method from the solver registry (default: {DEFAULT_SOLVER})",
    )
    add_chain_args(p)
    p.add_argument("--tol", type=float, metavar="M", help="stop when the tip is within M metres of the target")
    p.add_argument("--max-iter", type=int, metavar="N", help="maximum number of iterations per target")
    p.add_argument("--backend", metavar="NAME", help="backend of the solver (only for solvers that have backends)")
    p.add_argument(
        "--q0",
        metavar="Q1,Q2,...|nearest",
        help="start configuration [rad] in chain order (default: zero pose), or 'nearest': each target from the "
        "nearest pose of a seeded table of in-limit poses (fewer iterations on many targets)",
    )
    p.add_argument("--summary", action="store_true", help="print one summary line (targets, converged, median time)")
    p.set_defaults(func=run)


def _solver_class(name: str):
    from poppy_ctrl.ik import solver_class

    try:
        return solver_class(name)
    except ImportError as e:  # a registered solver whose optional dependency is missing
        raise InvalidInput(f'solver "{name}" is not available here: {e}') from None


def _accepts(cls, param: str) -> bool:
    params = inspect.signature(cls.__init__).parameters.values()
    return any(p.name == param or p.kind is inspect.Parameter.VAR_KEYWORD for p in params)


MAX_TOL = 1.0  # [m] a larger --tol accepts anything as converged


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from poppy_ctrl.ik.base import MAX_ITER, check_target
    from poppy_ctrl.io import check_outputs, read_csv_columns, write_csv

    # Validate everything before solving anything.
    check_outputs({"--out": args.out}, {"--targets": args.targets, "--urdf": args.urdf})
    check_range("--tol", args.tol, 0.0, MAX_TOL, "m", lo_open=True)
    check_range("--max-iter", args.max_iter, 1, MAX_ITER)
    targets = read_csv_columns(args.targets, TARGET_COLUMNS)
    for i, t in enumerate(targets):
        try:
            check_target(t)
        except InvalidInput as e:
            raise InvalidInput(f"{args.targets}: data row {i + 1}: {e}") from None
    chain = chain_from_args(args)
    cls = _solver_class(args.solver)
    options: dict[str, object] = {}
    if args.tol is not None:
        options["tol"] = args.tol
    if args.max_iter is not None:
        options["max_iter"] = args.max_iter
    if args.backend is not None:
        if not _accepts(cls, "backend"):
            raise InvalidInput(
                f'--backend "{args.backend}" applies only to solvers that have backends; '
                f'solver "{args.solver}" has none'
            )
        options["backend"] = args.backend
    solver = cls(chain, **options)
    q0 = None
    if args.q0 == "nearest":
        q0 = "nearest"
    elif args.q0 is not None:
        q0 = parse_vector(args.q0, "--q0", chain.n)
        if not chain.within_limits(q0, 1e-9):
            raise InvalidInput(
                f'--q0 "{args.q0}" is outside the joint limits [{np.round(chain.lower, 6).tolist()}, '
                f"{np.round(chain.upper, 6).tolist()}] rad of {chain.joint_names}"
            )

    batch = solver.solve_batch(np.asarray(targets, dtype=float).reshape(-1, 3), q0)
    if not ((batch.q >= chain.lower - 1e-9).all() and (batch.q <= chain.upper + 1e-9).all()):
        # defence in depth: never write an out-of-limit row
        raise JointLimitViolation(f"internal error: solver {args.solver} returned a configuration outside the limits")
    rows = [
        [*t.tolist(), *q.tolist(), int(c), e, int(k), ts]
        for t, q, c, e, k, ts in zip(targets, batch.q, batch.converged, batch.error_m, batch.iterations, batch.time_s)
    ]
    times, n_conv = batch.time_s, int(batch.converged.sum())
    header = [*TARGET_COLUMNS, *chain.joint_names, "converged", "error_m", "iterations", "time_s"]
    model = None if getattr(args, "urdf", None) else (args.model or "paper")
    write_csv(args.out, header, rows, meta={"kind": "ik", "model": model, "units": "rad"})
    if args.summary:
        print(
            f"ik ({args.solver}): {len(rows)} targets, {n_conv} converged, "
            f"median time {1e3 * float(np.median(times)):.3f} ms -> {args.out}"
        )
    return 0
