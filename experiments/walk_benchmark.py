"""Walk benchmark: every shipped walk scenario, generated and checked, in one run, by three generators.

Generators: the project's (footsteps -> CoM/ZMP plan -> swing paths -> whole-body tracking) with its own QP
tracker (``qp``) and with Placo's solver as the tracker (``placo``), and Placo's own walk pattern generator
on the same footsteps and timings (``placo_wpg``, :func:`poppy_ctrl.walking.placo_walk.placo_pattern_walk`;
it plans at a constant CoM height, so it refuses the rising-CoM walk). Every walk is checked by the same
independent checker with the same limits (:func:`poppy_ctrl.walking.checked.check_generated`).

Per scenario and generator: walk duration, generation time and its ratio to real time (target: >= 50x
faster than real time), both wall time (the first, checked run) and CPU time (``time.process_time``, median
of ``--repeat`` generations; the project's generator warm: the swing optimiser built, each step shape's
swing solved once, the CoM plan's QP structure re-used; Placo's pattern generator loads its model every
time, which is part of its cost), the CPU time relative to ``qp`` in the same run, min multibody ZMP margin,
peak torque ratio (joint), max stance slip, CoM tracking error (the multibody CoM of the written samples
against the generator's own plan) and the checks that failed. Writes ``walk_benchmark.csv`` (the data) then
``walk_benchmark.md`` (the table, with the environment).

Usage: ``.venv/bin/python experiments/walk_benchmark.py --out outputs/walk_benchmark [--smoke] [--scenario NAME]
[--repeat 3] [--generator qp]``
(``--smoke``: the two in-place walks only; ``--scenario forward_real``: ``tasks/walk_forward_real.toml`` only,
repeatable; ``--generator``: only these generators, repeatable).
"""

from __future__ import annotations

import argparse
import csv
import sys
import time
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from poppy_ctrl.environment import environment  # noqa: E402
from poppy_ctrl.exceptions import InvalidInput  # noqa: E402
from poppy_ctrl.io import atomic_write, write_csv  # noqa: E402
from poppy_ctrl.scenarios.walk import load_walk_scenario  # noqa: E402
from poppy_ctrl.walking.checked import check_generated  # noqa: E402
from poppy_ctrl.walking.generator import WalkGenerator  # noqa: E402
from poppy_ctrl.walking.placo_walk import placo_pattern_walk  # noqa: E402

GENERATORS = ("qp", "placo", "placo_wpg")
COLUMNS = ["scenario", "model", "generator", "duration_s", "generation_s", "real_time_factor", "generation_cpu_s",
           "real_time_factor_cpu", "cpu_vs_qp", "min_zmp_margin_mm", "peak_torque_ratio", "peak_torque_joint",
           "max_slip_mm", "com_tracking_mm", "passed", "failed_checks"]  # fmt: skip


def row(path: Path, generator: str, repeat: int = 3) -> list:
    """One row (without ``cpu_vs_qp``, filled in by main), or InvalidInput if the generator refuses the walk."""
    sc = load_walk_scenario(path)
    if generator == "placo_wpg":

        def generate():
            return placo_pattern_walk(sc.spec)
    else:
        gen = WalkGenerator(sc.spec.model, stepper=generator)

        def generate():
            return gen.generate(sc.spec)

    r = check_generated(generate())
    cpu = []
    for _ in range(repeat):
        t0 = time.process_time()
        generate()
        cpu.append(time.process_time() - t0)
    cpu_s = float(np.median(cpu))
    w, rep = r.walk, r.report
    joint, peak = max(rep.peak_torque_ratio.items(), key=lambda kv: kv[1])
    slip = max(c.worst for c in rep.checks if c.name == "slip_position")
    com_err = float(np.max(np.linalg.norm(rep.com - w.com_plan, axis=1)))
    failed = ";".join(c.name for c in rep.failed)
    return [sc.name, sc.spec.model, generator, float(w.t[-1]), w.timings["total"], float(w.t[-1]) / w.timings["total"],
            cpu_s, float(w.t[-1]) / cpu_s, float("nan"), 1000 * rep.min_zmp_margin, peak, joint, 1000 * slip,
            1000 * com_err, int(rep.passed), failed or "-"]  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", type=Path, default=Path("outputs/walk_benchmark"))
    p.add_argument("--smoke", action="store_true", help="the in-place walks only")
    p.add_argument("--scenario", action="append", default=[], metavar="NAME",
                   help="only tasks/walk_NAME.toml (repeatable)")  # fmt: skip
    p.add_argument("--repeat", type=int, default=3, help="CPU-timed generations per walk (median; default 3)")
    p.add_argument("--generator", action="append", choices=GENERATORS, default=[],
                   help="only this generator (repeatable; default: all)")  # fmt: skip
    args = p.parse_args(argv)
    if args.repeat < 1:
        p.error(f"--repeat {args.repeat} must be >= 1")
    generators = [g for g in GENERATORS if g in args.generator] if args.generator else list(GENERATORS)
    paths = sorted((REPO / "tasks").glob("walk_in_place_*.toml" if args.smoke else "walk_*.toml"))
    if args.scenario:
        known = {q.stem.removeprefix("walk_"): q for q in paths}
        unknown = [n for n in args.scenario if n not in known]
        if unknown:
            p.error(f"unknown scenario {unknown[0]!r}; shipped: {sorted(known)}")
        paths = [known[n] for n in args.scenario]
    args.out.mkdir(parents=True, exist_ok=True)
    rows, refused = [], []
    for path in tqdm(paths, desc="walks", disable=None):  # a progress bar on a TTY
        ours = None
        for generator in generators:
            try:
                r = row(path, generator, args.repeat)
            except InvalidInput as e:
                refused.append(f"{generator} refused {path.stem.removeprefix('walk_')}: {e}")
                print("walk_benchmark:", refused[-1], flush=True)
                continue
            if generator == "qp":
                ours = r[COLUMNS.index("generation_cpu_s")]
            if ours is not None:
                r[COLUMNS.index("cpu_vs_qp")] = r[COLUMNS.index("generation_cpu_s")] / ours
            rows.append(r)
            print("walk_benchmark:", ", ".join(f"{c}={v:.3g}" if isinstance(v, float) else f"{c}={v}"
                                          for c, v in zip(COLUMNS, rows[-1])), flush=True)  # fmt: skip
    write_csv(args.out / "walk_benchmark.csv", COLUMNS, rows)
    with (args.out / "walk_benchmark.csv").open(newline="") as f:
        data = list(csv.DictReader(f))
    lines = ["# Walk benchmark", "", "| scenario | model | generator | duration [s] | generation wall [s] | "
             "real time / wall | generation CPU [s] | real time / CPU | CPU / qp's | min ZMP margin [mm] | "
             "peak torque / stall | max slip [mm] | CoM tracking [mm] | failed checks |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for d in data:
        ratio = float(d["cpu_vs_qp"])
        lines.append(
            f"| {d['scenario']} | {d['model']} | {d['generator']} | {float(d['duration_s']):.1f} | "
            f"{float(d['generation_s']):.2f} | "
            f"{float(d['real_time_factor']):.1f} | {float(d['generation_cpu_s']):.3f} | "
            f"{float(d['real_time_factor_cpu']):.1f} | {'-' if ratio != ratio else f'{ratio:.1f}'} | "
            f"{float(d['min_zmp_margin_mm']):.1f} | "
            f"{float(d['peak_torque_ratio']):.2f} ({d['peak_torque_joint']}) | {float(d['max_slip_mm']):.4f} | "
            f"{float(d['com_tracking_mm']):.2f} | {'none' if d['passed'] == '1' else d['failed_checks']} |"
        )
    lines += ["", *(f"- {x}" for x in refused)] if refused else []
    lines += [
        "",
        f"CPU time: median of {args.repeat} generations per walk (the project's generator warm).",
        "",
        "Environment: " + ", ".join(f"{k} {v}" for k, v in environment(["pin", "casadi", "daqp"])),
        "",
    ]
    with atomic_write(args.out / "walk_benchmark.md") as f:
        f.write("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
