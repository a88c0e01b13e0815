"""The Markdown summary of a sweep's table, with its plots (matplotlib, Agg).

- **Robustness map**: the smallest push margin over the directions (``min_push_n``, N; without pushes: 1 if
  the walk stays up, else 0) over ``summary.x`` x ``summary.y``, one panel per value of ``summary.panel``; each
  cell shows the best point over the other parameters (a cell of points that are all infeasible is blank).
- **Pareto front**: simulated steady speed against the push margin of every point that stays up, the points no
  other beats in both marked.
- **Fastest points**: per panel value, the fastest point that stays up with every push margin >=
  ``summary.min_push`` and a peak torque <= ``summary.max_torque_ratio`` of stall.
"""

from __future__ import annotations

import math
from pathlib import Path

from poppy_ctrl.scenarios.sweep import Sweep


def _margin(r: dict) -> float | None:
    """The robustness figure of a row: min push margin [N] (or stayed up 1 / fell 0 without pushes)."""
    if r.get("status") != "ok" or r.get("fell") is None:
        return None
    if "min_push_n" in r:
        return r["min_push_n"]
    return 0.0 if r["fell"] else 1.0


def _speed(r: dict) -> float | None:
    v = r.get("steady_speed_m_s")
    return None if v is None or (isinstance(v, float) and math.isnan(v)) else float(v)


def pareto(points: list[tuple[float, float]]) -> list[int]:
    """Indices of the points (speed, margin) that no other point beats in both (ties kept)."""
    front = []
    for i, (s, m) in enumerate(points):
        if not any((s2 >= s and m2 >= m) and (s2 > s or m2 > m) for s2, m2 in points):
            front.append(i)
    return sorted(front, key=lambda i: points[i][0])


def fastest(rows: list[dict], min_push: float, max_torque: float) -> dict | None:
    ok = [r for r in rows if _margin(r) is not None and not r["fell"] and _speed(r) is not None
          and (_margin(r) >= min_push if "min_push_n" in r else True)
          and r["peak_torque_ratio"] <= max_torque]  # fmt: skip
    return max(ok, key=_speed, default=None)


def _settings(sweep: Sweep) -> str:
    swept = {n.split(".", 1)[1] for n in sweep.names if n.startswith("simulate.")}
    return ", ".join(f"{k} {'swept' if k in swept else v}" for k, v in sweep.simulate.items())


def _pushes(sweep: Sweep) -> str:
    p = sweep.pushes
    if p is None:
        return "none"
    what = (f"{' then '.join(f'{f:g}' for f in p['forces'])} N (pass/fail)" if p["mode"] == "threshold"
            else f"largest survived up to {p['push_max']:g} N (resolution {p['resolution']:g} N)")  # fmt: skip
    return f"{', '.join(p['directions'])} at single support {p['support']}, 0.1 s, {what}"


def _fmt(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def write_summary(sweep: Sweep, rows: list[dict], out: str | Path, wall_s: float | None = None) -> Path:
    """Write ``OUT.md`` with ``OUT_map.png`` and ``OUT_pareto.png`` beside the output ``out``; returns the .md."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    out = Path(out)
    md = out.with_suffix(".md")
    s = sweep.summary
    x, y, panel = s["x"], s["y"], s["panel"]
    rows = sorted(rows, key=lambda r: r["point"])
    n_ok = sum(r["status"] == "ok" for r in rows)
    n_up = sum(r["status"] == "ok" and not r.get("fell") for r in rows)
    lines = [
        f"# Sweep {sweep.name}",
        "",
        sweep.description,
        "",
        f"{len(rows)} of {sweep.size} points: {n_ok} simulated ({n_up} stay up), "
        f"{sum(r['status'] == 'infeasible' for r in rows)} infeasible, {sum(r['status'] == 'error' for r in rows)} "
        f"errors. Replay: {_settings(sweep)}; pushes: {_pushes(sweep)}."
        + (f" Wall time {wall_s:.0f} s." if wall_s is not None else ""),
        "",
    ]
    panels = sorted({r[panel] for r in rows}) if panel else [None]
    if x and y:
        xs, ys = sorted({r[x] for r in rows}), sorted({r[y] for r in rows})
        fig, axes = plt.subplots(1, len(panels), figsize=(3.2 * len(panels) + 1, 3.2), squeeze=False)
        tables = []
        vmax = max([m for r in rows if (m := _margin(r)) is not None] or [1.0])
        for ax, pv in zip(axes[0], panels):
            grid = np.full((len(ys), len(xs)), np.nan)
            for r in rows:
                if panel and r[panel] != pv:
                    continue
                m = _margin(r)
                if m is None:
                    continue
                i, j = ys.index(r[y]), xs.index(r[x])
                grid[i, j] = m if np.isnan(grid[i, j]) else max(grid[i, j], m)
            im = ax.imshow(grid, origin="lower", aspect="auto", vmin=0, vmax=vmax, cmap="viridis")
            ax.set_xticks(range(len(xs)), [f"{v:g}" for v in xs])
            ax.set_yticks(range(len(ys)), [f"{v:g}" for v in ys])
            ax.set_xlabel(x)
            if ax is axes[0][0]:
                ax.set_ylabel(y)
            ax.set_title(f"{panel} = {pv:g}" if panel else "")
            for i in range(len(ys)):
                for j in range(len(xs)):
                    if not np.isnan(grid[i, j]):
                        colour = "k" if grid[i, j] > 0.6 * vmax else "w"
                        ax.text(j, i, f"{grid[i, j]:g}", ha="center", va="center", color=colour, fontsize=8)
            tables.append((pv, grid))
        fig.colorbar(im, ax=axes[0].tolist(), label="min push margin [N]" if sweep.pushes else "stays up")
        map_png = out.with_name(out.stem + "_map.png")
        fig.savefig(map_png, dpi=110, bbox_inches="tight")
        plt.close(fig)
        lines += [
            "## Robustness map",
            "",
            f"The smallest push margin over the directions [N], best over the other parameters, per {x} x {y}"
            + (f", one panel per {panel}" if panel else "")
            + " (blank: no walkable point).",
            "",
            f"![robustness map]({map_png.name})",
            "",
        ]
        for pv, grid in tables:
            head = f"{panel} = {pv:g}: " if panel else ""
            lines += [f"| {head}{y} \\ {x} | " + " | ".join(f"{v:g}" for v in xs) + " |",
                      "|---|" + "---|" * len(xs)]  # fmt: skip
            for i in reversed(range(len(ys))):
                cells = ["" if np.isnan(m) else f"{m:g}" for m in grid[i]]
                lines.append(f"| {ys[i]:g} | " + " | ".join(cells) + " |")
            lines.append("")
    up = [r for r in rows if _margin(r) is not None and not r["fell"] and _speed(r) is not None]
    if up:
        pts = [(_speed(r), _margin(r)) for r in up]
        front = pareto(pts)
        fig, ax = plt.subplots(figsize=(5, 3.5))
        ax.scatter([p[0] for p in pts], [p[1] for p in pts], s=12, c="0.6", label="stays up")
        ax.plot([pts[i][0] for i in front], [pts[i][1] for i in front], "o-", c="C3", label="Pareto front")
        ax.set_xlabel("steady speed [m/s] (simulated)")
        ax.set_ylabel("min push margin [N]" if sweep.pushes else "stays up")
        ax.legend()
        pareto_png = out.with_name(out.stem + "_pareto.png")
        fig.savefig(pareto_png, dpi=110, bbox_inches="tight")
        plt.close(fig)
        names = list(sweep.names)
        lines += ["## Pareto front: speed against push margin", "", f"![Pareto front]({pareto_png.name})", "",
                  "| " + " | ".join([*names, "speed [m/s]", "min push [N]", "peak torque / stall"]) + " |",
                  "|" + "---|" * (len(names) + 3)]  # fmt: skip
        for i in front:
            r = up[i]
            lines.append("| " + " | ".join([*(_fmt(r[n]) for n in names), f"{_speed(r):.4f}", _fmt(_margin(r)),
                                            f"{r['peak_torque_ratio']:.2f}"]) + " |")  # fmt: skip
        lines.append("")
    lines += [
        f"## Fastest point staying up with push margins >= {s['min_push']:g} N and peak torque <= "
        f"{s['max_torque_ratio']:g} of stall",
        "",
        f"| {panel or 'all'} | point | " + " | ".join(sweep.names) + " | speed [m/s] | min push [N] |",
        "|" + "---|" * (len(sweep.names) + 4),
    ]
    for pv in panels:
        best = fastest([r for r in rows if not panel or r[panel] == pv], s["min_push"], s["max_torque_ratio"])
        if best is None:
            lines.append(f"| {_fmt(pv)} | none | " + " | ".join("" for _ in sweep.names) + " | | |")
        else:
            lines.append(f"| {_fmt(pv)} | {best['point']} | " + " | ".join(_fmt(best[n]) for n in sweep.names)
                         + f" | {_speed(best):.4f} | {_fmt(_margin(best))} |")  # fmt: skip
    reasons: dict[str, int] = {}
    for r in rows:
        if r["status"] != "ok":
            key = r["reason"].split(":")[0] + ": " + r["reason"].split(":", 1)[-1].strip()[:80]
            reasons[key] = reasons.get(key, 0) + 1
    if reasons:
        lines += ["", "## Points not simulated", "", "| reason | points |", "|---|---|"]
        lines += [f"| {k.replace('|', '/')} | {v} |" for k, v in sorted(reasons.items(), key=lambda kv: -kv[1])]
    md.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return md
