"""``poppy-ctrl fk``: tip position for joint angles (one configuration or a CSV batch)."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

from poppy_ctrl.cli.common import UNITS, add_chain_args, chain_from_args, parse_vector, to_rad
from poppy_ctrl.exceptions import InvalidInput

if TYPE_CHECKING:
    import numpy as np


def add_parser(sub) -> None:
    p = sub.add_parser(
        "fk",
        help="forward kinematics: tip position in the base frame",
        description="Tip position [m] in the base frame for joint angles given with --q or as a CSV batch "
        "(--in Q.csv with one column per chain joint, named by the joint; --out OUT.csv).",
    )
    add_chain_args(p)
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument("--q", metavar="Q1,Q2,...", help="joint angles in chain order")
    src.add_argument("--in", dest="inp", metavar="Q.csv", help="CSV with one column per chain joint")
    p.add_argument("--out", metavar="OUT.csv", help="with --in: write x,y,z per row here (default: stdout)")
    p.add_argument("--units", choices=UNITS, default="rad", help="angle units of the input (default: rad)")
    p.add_argument(
        "--paper",
        action="store_true",
        help="also print the paper's frame (cm, X lateral to the tip's side, Y back, Z up; base pelvis)",
    )
    p.set_defaults(func=run)


def _check_limits(chain, q: np.ndarray, where: str) -> None:
    import numpy as np

    if not chain.within_limits(q, 1e-9):
        raise InvalidInput(
            f"{where}: {np.round(q, 6).tolist()} rad is outside the joint limits "
            f"[{np.round(chain.lower, 6).tolist()}, {np.round(chain.upper, 6).tolist()}] of {chain.joint_names}"
        )


def run(args: argparse.Namespace) -> int:
    from poppy_ctrl.io import check_outputs, read_csv_columns, write_csv
    from poppy_ctrl.kinematics.frames import pelvis_to_paper

    if args.q is not None and args.out is not None:
        raise InvalidInput(f'--out "{args.out}" applies only with --in (a batch); with --q the result is printed')
    if args.inp is not None and args.paper:
        raise InvalidInput("--paper applies only with --q (one configuration); the batch output is in metres")
    check_outputs({"--out": args.out}, {"--in": args.inp, "--urdf": args.urdf})
    chain = chain_from_args(args)
    if args.q is not None:
        q = to_rad(parse_vector(args.q, "--q", chain.n), args.units)
        _check_limits(chain, q, "--q")
        p = chain.fk(q)
        print(f"{chain.tip} in {chain.base} [m]: x={p[0]:.6f} y={p[1]:.6f} z={p[2]:.6f}")
        if args.paper:
            if chain.base != "pelvis":
                raise InvalidInput(f'--paper needs the base frame "pelvis" (the paper\'s base), not "{chain.base}"')
            c = pelvis_to_paper(p, side="right" if chain.tip.startswith("r_") else "left")
            print(f"paper frame [cm]: X={c[0]:.4f} Y={c[1]:.4f} Z={c[2]:.4f}")
        return 0
    qs = to_rad(read_csv_columns(args.inp, chain.joint_names), args.units)
    rows = []
    for i, q in enumerate(qs):
        _check_limits(chain, q, f"{args.inp} data row {i + 1}")
        rows.append([*chain.fk(q).tolist(), *q.tolist()])
    header = ["x", "y", "z", *chain.joint_names]
    if args.out:
        write_csv(args.out, header, rows)
    else:
        print(",".join(header))
        for r in rows:
            print(",".join(repr(v) for v in r))
    return 0
