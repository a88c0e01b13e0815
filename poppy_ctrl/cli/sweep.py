"""``poppy-ctrl sweep``: run a gait and robustness sweep (a sweep file) on Dask; one row per point.

Every point of the sweep file (a base walk with parameters varied over grids, ranges or random samples) is
one task: generate the walk, check it, replay it in MuJoCo (open or closed loop, the file's P gain) and push
it in each direction. The tasks run on a local Dask cluster of --workers processes (default: the machine's
cores) or on an existing one (--scheduler tcp://HOST:8786). Each finished point is appended to OUT's CSV
at once and OUT.parquet is kept a recent snapshot, so a crash or Ctrl-C (exit 130) leaves a valid output that
--resume continues. At the end a Markdown summary with plots is written beside OUT. Needs the `cluster` and
`sim` extras.
"""

from __future__ import annotations

import argparse

from poppy_ctrl.exceptions import InvalidInput

SCHEDULER_SCHEMES = ("tcp://", "tls://", "ucx://", "inproc://")


def add_parser(sub) -> None:
    p = sub.add_parser(
        "sweep",
        help="run a gait / robustness sweep on Dask (Parquet + CSV, one row per point, Markdown summary)",
        description=__doc__.split("\n\n")[1].replace("\n", " "),
    )
    p.add_argument("sweep", metavar="SWEEP.toml", help="sweep file (tasks/sweep_*.toml; tasks/README.md)")
    p.add_argument("--out", required=True, metavar="RESULTS.parquet", help="results table (CSV written beside it)")
    p.add_argument("--workers", type=int, metavar="N", help="local worker processes (default: the machine's cores)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="an existing Dask scheduler, e.g. tcp://HOST:8786")
    p.add_argument("--resume", action="store_true", help="continue OUT: skip the points already in it")
    p.add_argument("--yes", action="store_true", help="run a sweep of more than 10^6 points")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from poppy_ctrl.io import check_input_path
    from poppy_ctrl.scenarios.sweep import LARGE, load_sweep

    check_input_path(args.sweep, "sweep file")
    if args.workers is not None and args.scheduler is not None:
        raise InvalidInput("--workers and --scheduler both say where to run; give one of them")
    if args.workers is not None and not 1 <= args.workers <= 1024:
        raise InvalidInput(f"--workers {args.workers} is outside [1, 1024]")
    if args.scheduler is not None and not args.scheduler.startswith(SCHEDULER_SCHEMES):
        raise InvalidInput(f'--scheduler "{args.scheduler}" must be an address like tcp://HOST:8786')
    sweep = load_sweep(args.sweep)
    if sweep.size > LARGE and not args.yes:
        raise InvalidInput(f"{args.sweep} has {sweep.size:.3g} points (more than {LARGE:.0e}); give --yes to run it")
    from poppy_ctrl.sweep.runner import check_output, require_cluster_extra, run_sweep, sweep_columns

    require_cluster_extra()
    from poppy_ctrl.sweep.results import read_rows
    from poppy_ctrl.sweep.summary import write_summary

    check_output(sweep, args.out, args.resume)  # before any cluster starts
    o = run_sweep(sweep, args.out, workers=args.workers, scheduler=args.scheduler, resume=args.resume,
                  progress=not args.no_progress)  # fmt: skip
    rows = read_rows(args.out, sweep_columns(sweep))
    md = write_summary(sweep, rows, args.out, o.wall_s)
    rate = o.done / o.wall_s if o.wall_s > 0 else 0.0
    print(
        f"sweep {sweep.name}: {o.done} points run ({o.skipped} already in {args.out}) of {o.total} on {o.workers} "
        f"workers in {o.wall_s:.1f} s ({rate:.2f} points/s); {o.infeasible} infeasible, {o.errors} errors, "
        f"{o.fell} fell; wrote {args.out}, its .csv and {md}"
    )
    return 0
