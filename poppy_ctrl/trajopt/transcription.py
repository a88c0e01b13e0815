"""The swing as a parametric NLP: joint-space multiple shooting with piecewise-constant jerk.

Time is normalised, ``tau = t / T`` in [0, 1], with ``N`` equal intervals of ``h = 1 / N``. The state
at knot k is ``x_k = (q_k, v_k, a_k)``: joint angles [rad] and their first and second derivatives with
respect to ``tau`` (``v = T qd``, ``a = T^2 qdd``); the control on interval k is the constant
``tau``-jerk ``j_k`` (``= T^3 d3q/dt3``). The shooting map is the exact integral of a triple integrator,
so ``q`` is a C2 piecewise cubic and every quantity between knots is known exactly. Normalising time
keeps the NLP's numbers O(1) for any duration and makes the duration a parameter of the bounds only.

Cost: ``COST_SCALE * h * sum_k |j_k|^2`` -- the integral of the squared jerk, all joints weighted
equally (in seconds it is this times ``T^-5``) -- plus a flatness regulariser
``w_tilt * h * sum_k |n_xy(q_k) - r_k|^2`` over the interior knots, where ``n_xy`` is the horizontal part
of the sole normal and ``r_k`` blends the start's and the end's (min-jerk in ``tau``; 0 for flat ends).
Without it the jerk optimum rides the edge of the tilt cone everywhere; with it the sole stays as flat as
the endpoints allow and an unavoidable end tilt (a lateral offset under the hip) is spread over the swing.

Constraints (row blocks are named, so a failed solve can say which requirement it could not meet):

- ``dynamics``: ``x_{k+1} - F(x_k, j_k) = 0`` (the form fatrop's structure detection expects);
- ``start``/``end``: ``x_0 = (q_start, 0, 0)``, ``x_N = (q_end, 0, 0)``: rest at both ends;
- ``joint limits``: knot angles are variable bounds; between knots the cubic's Bezier control points
  ``q + h v / 3`` and ``q + 2 h v / 3 + h^2 a / 6`` are bounded too, so by the convex-hull property the
  limits hold at *every* instant, not only at the knots;
- ``speed limits``: likewise for the quadratic ``qd``: knot values and ``v + h a / 2`` within
  ``T * velocity_limit``;
- at each interior knot and at ``checkpoints`` points inside each interval (the sole pose from the
  symbolic FK): ``tilt`` (sole normal z component >= cos(tilt_tol)), ``ground`` (sole centre at or above
  the ground plus a safety margin), ``sole corners`` (the 4 corners at or above the ground minus the
  endpoints' own corner depth, plus the margin); and at each knot and ``bar_checkpoints`` points per
  interval, ``obstacle i`` (centre and corners above the i-th bar's profile: its height on
  ``[x0 - 3 mm, x1 + 3 mm]``, smoothly (C2) down to 0 over 7 mm more on each side). These hold at the
  sampled instants only; the planner validates the result at 1 kHz and re-solves with larger margins if a
  requirement is missed in between;
- ``clearance``: the sole centre at the mid-swing knot at or above the clearance height.

Variables are ordered stage by stage ``[x_0, j_0, x_1, j_1, ..., x_N]`` and each stage's constraints
follow its dynamics rows, so fatrop can use the OCP structure (``structure_detection="manual"``).
Solvers: fatrop (structure-exploiting interior point) and IPOPT (MUMPS), both with the exact Hessian.
Neither uses the multipliers of a previous solve: casadi's fatrop interface initialises the duals
itself, and IPOPT's warm-start mode (``warm_start_init_point``) was measured 3-4x slower on
neighbouring steps than a plain primal start, so a warm start is the previous primal solution.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from poppy_ctrl.exceptions import InvalidInput
from poppy_ctrl.interrupt import interruptible
from poppy_ctrl.kinematics.robot import Chain
from poppy_ctrl.trajopt.request import OBSTACLE_MARGIN, OBSTACLE_RAMP, SOLE_HALF_LENGTH, SOLE_HALF_WIDTH
from poppy_ctrl.trajopt.symbolic_fk import fk_function

SOLVERS = ("ipopt", "fatrop")
POSITION_MARGIN = 1e-6  # [rad] the NLP's joint limits are this much inside the model's
SPEED_MARGIN = 0.995  # the NLP's speed limits are this fraction of the motors'
INF_X = 1e3  # [m] stands for an infinite bar end (keeps derivatives finite)
COST_SCALE = 1e-3  # objective scaling (tau-jerks are O(10..100))

# Sole sample points in the sole frame: the centre, then the four corners.
SOLE_POINTS = np.array(
    [
        [0.0, 0.0, 0.0],
        [SOLE_HALF_LENGTH, SOLE_HALF_WIDTH, 0.0],
        [SOLE_HALF_LENGTH, -SOLE_HALF_WIDTH, 0.0],
        [-SOLE_HALF_LENGTH, SOLE_HALF_WIDTH, 0.0],
        [-SOLE_HALF_LENGTH, -SOLE_HALF_WIDTH, 0.0],
    ]
)


def smoothstep(u):
    """C2 step: 0 for u <= 0, 1 for u >= 1, ``6u^5 - 15u^4 + 10u^3`` in between."""
    c = ca.fmin(ca.fmax(u, 0.0), 1.0)
    return c**3 * (10.0 - 15.0 * c + 6.0 * c**2)


def bar_profile(x, x0, x1, height):
    """Smoothed bar height at ``x``: ``height`` on [x0 - margin, x1 + margin], 0 beyond the ramps."""
    lo = x0 - OBSTACLE_MARGIN - OBSTACLE_RAMP
    hi = x1 + OBSTACLE_MARGIN + OBSTACLE_RAMP
    return height * smoothstep((x - lo) / OBSTACLE_RAMP) * smoothstep((hi - x) / OBSTACLE_RAMP)


def bar_profile_np(x: np.ndarray, x0: float, x1: float, height: float) -> np.ndarray:
    """NumPy twin of :func:`bar_profile` (used to report, never to validate)."""

    def s(u):
        c = np.clip(u, 0.0, 1.0)
        return c**3 * (10.0 - 15.0 * c + 6.0 * c**2)

    lo = x0 - OBSTACLE_MARGIN - OBSTACLE_RAMP
    hi = x1 + OBSTACLE_MARGIN + OBSTACLE_RAMP
    return height * s((x - lo) / OBSTACLE_RAMP) * s((hi - x) / OBSTACLE_RAMP)


def shoot(x, j, h: float, n: int):
    """Exact triple-integrator step over ``h``: state (q, v, a) stacked (3n,), jerk (n,)."""
    q, v, a = x[:n], x[n : 2 * n], x[2 * n :]
    return ca.vertcat(
        q + h * v + h**2 / 2 * a + h**3 / 6 * j,
        v + h * a + h**2 / 2 * j,
        a + h * j,
    )


@dataclass(frozen=True)
class NLPSolution:
    """Raw outcome of one NLP solve (normalised time, see the module docstring).

    Attributes:
        x: knot states, shape (N + 1, 3n) as (q, v, a); j: jerks, shape (N, n).
        w, lam_g, lam_x: the full primal vector and multipliers (for warm starts).
        success: the solver's own success flag; status: its return status text.
        iterations: solver iterations; time_s: wall time of the solver call [s].
        violations: worst violation [NLP units] per named constraint block.
    """

    x: np.ndarray
    j: np.ndarray
    w: np.ndarray
    lam_g: np.ndarray
    lam_x: np.ndarray
    success: bool
    status: str
    iterations: int
    time_s: float
    violations: dict[str, float]


class SwingNLP:
    """The parametric swing NLP for one chain, built once and solved many times.

    ``n_bars`` (terrain bars), ``intervals`` and ``checkpoints`` fix the structure; everything else
    (endpoint configurations, duration, ground, clearance, bars, tilt tolerance) is a parameter or a
    bound, so neighbouring steps re-use the same solver.
    """

    @interruptible()  # building it runs CasADi C++ that may swallow a Ctrl-C
    def __init__(
        self,
        chain: Chain,
        intervals: int = 16,
        n_bars: int = 0,
        checkpoints: int = 1,
        bar_checkpoints: int = 3,
        solver: str = "ipopt",
        solver_options: dict | None = None,
    ):
        if solver not in SOLVERS:
            from poppy_ctrl.exceptions import UnknownName

            raise UnknownName("NLP solver", solver, SOLVERS)
        if intervals < 4 or intervals % 2:
            raise InvalidInput(f"intervals = {intervals} must be an even integer >= 4 (mid-swing is a knot)")
        if checkpoints < 0 or bar_checkpoints < 0:
            raise InvalidInput(f"checkpoints = {checkpoints}, bar_checkpoints = {bar_checkpoints} must be >= 0")
        self.chain = chain
        self.n = n = chain.n
        self.N = N = intervals
        self.n_bars = n_bars
        self.checkpoints = checkpoints
        self.bar_checkpoints = bar_checkpoints
        self.solver_name = solver
        self.h = h = 1.0 / N
        nx = 3 * n
        fk = fk_function(chain)

        # Parameters: q_start, q_end, ground z, corner allowance, cos(tilt_tol), clearance z, bars.
        P_qs = ca.SX.sym("q_start", n)
        P_qe = ca.SX.sym("q_end", n)
        P_ground = ca.SX.sym("ground_z")
        P_allow = ca.SX.sym("allowance")
        P_cos = ca.SX.sym("cos_tilt")
        P_clear = ca.SX.sym("clearance_z")
        P_wtilt = ca.SX.sym("tilt_weight")
        P_margin = ca.SX.sym("height_margin")
        P_n0 = ca.SX.sym("normal_start_xy", 2)
        P_n1 = ca.SX.sym("normal_end_xy", 2)
        P_bars = ca.SX.sym("bars", 3 * n_bars)
        self.p_sym = ca.vertcat(P_qs, P_qe, P_ground, P_allow, P_cos, P_clear, P_wtilt, P_margin, P_n0, P_n1, P_bars)

        X = [ca.SX.sym(f"x{k}", nx) for k in range(N + 1)]
        J = [ca.SX.sym(f"j{k}", n) for k in range(N)]
        w = []
        for k in range(N):
            w += [X[k], J[k]]
        w.append(X[N])
        self.w_sym = ca.vertcat(*w)
        self.nw = self.w_sym.numel()

        pts = ca.DM(SOLE_POINTS.T)  # (3, 5)

        def pose_rows(q, flat: bool, bars: bool):
            """Cartesian path rows for one configuration: ([(name, expr, lb, ub), ...], sole points)."""
            p, R = fk(q)
            world = ca.repmat(p, 1, SOLE_POINTS.shape[0]) + R @ pts  # (3, 5)
            rows = []
            if flat:
                rows += [
                    ("tilt", R[2, 2] - P_cos, 0.0, ca.inf),
                    ("ground", world[2, 0] - P_ground - P_margin, 0.0, ca.inf),
                    ("sole corners", (world[2, 1:] - P_ground + P_allow - P_margin).T, 0.0, ca.inf),
                ]
            for i in range(n_bars if bars else 0):
                x0, x1, hb = P_bars[3 * i], P_bars[3 * i + 1], P_bars[3 * i + 2]
                prof = ca.vertcat(*[bar_profile(world[0, c], x0, x1, hb) for c in range(SOLE_POINTS.shape[0])])
                rows.append((f"obstacle {i}", world[2, :].T - P_ground + P_allow - P_margin - prof, 0.0, ca.inf))
            return rows, world

        # Fractions of an interval where the pose is checked: (fraction, flat rows?, bar rows?).
        fracs = {c / (checkpoints + 1) for c in range(1, checkpoints + 1)}
        bar_fracs = {c / (bar_checkpoints + 1) for c in range(1, bar_checkpoints + 1)} if n_bars else set()
        inner = [(f, f in fracs, f in bar_fracs) for f in sorted(fracs | bar_fracs)]

        g, lbg, ubg, names = [], [], [], []

        def add(name, expr, lb, ub):
            expr = ca.vec(expr)
            m = expr.numel()
            g.append(expr)
            lbg.append(np.broadcast_to(np.asarray(lb, dtype=float), (m,)) if not isinstance(lb, str) else lb)
            ubg.append(np.broadcast_to(np.asarray(ub, dtype=float), (m,)) if not isinstance(ub, str) else ub)
            names.append((name, m))

        zeros = ca.DM.zeros(2 * n)
        tilt_cost = 0
        for k in range(N):
            xk, jk = X[k], J[k]
            add("dynamics", X[k + 1] - shoot(xk, jk, h, n), 0.0, 0.0)
            qk, vk, ak = xk[:n], xk[n : 2 * n], xk[2 * n :]
            if k == 0:
                add("start", xk - ca.vertcat(P_qs, zeros), 0.0, 0.0)
            # Bezier control points of q (cubic) and qd (quadratic) inside interval k.
            add("joint limits", ca.vertcat(qk + h * vk / 3, qk + 2 * h * vk / 3 + h**2 * ak / 6), "qlo2", "qhi2")
            add("speed limits", vk + h * ak / 2, "vlo", "vhi")
            if k > 0:
                # Flatness regulariser: the sole normal's horizontal part follows a smooth blend of the
                # endpoints' (0 for flat endpoints), so unavoidable end tilts are spread, not delayed.
                tau = k * h
                blend = tau**3 * (10 - 15 * tau + 6 * tau**2)
                Rk = fk(qk)[1]
                ref = (1 - blend) * P_n0 + blend * P_n1
                tilt_cost += (Rk[0, 2] - ref[0]) ** 2 + (Rk[1, 2] - ref[1]) ** 2
                rows, world = pose_rows(qk, True, True)
                for r in rows:
                    add(*r)
                if k == N // 2:
                    add("clearance", world[2, 0] - P_clear, 0.0, ca.inf)
            for frac, flat, bars in inner:
                s = frac * h
                qc = qk + s * vk + s**2 / 2 * ak + s**3 / 6 * jk
                rows, _ = pose_rows(qc, flat, bars)
                for r in rows:
                    add(*r)
        add("end", X[N] - ca.vertcat(P_qe, zeros), 0.0, 0.0)

        self.g_sym = ca.vertcat(*g)
        self.ng = self.g_sym.numel()
        self._lbg_template = lbg
        self._ubg_template = ubg
        self.row_names = names
        self._row_index = self._index_rows(names)
        f = COST_SCALE * h * sum(ca.sumsqr(jk) for jk in J) + P_wtilt * h * tilt_cost
        self.f_sym = f
        self.nlp = {"x": self.w_sym, "p": self.p_sym, "f": f, "g": self.g_sym}
        self.g_fun = ca.Function("g", [self.w_sym, self.p_sym], [self.g_sym])
        self.solver = self._make_solver(solver, solver_options or {})

    # ------------------------------------------------------------------ construction helpers
    @staticmethod
    def _index_rows(names):
        idx, start = {}, 0
        for name, m in names:
            idx.setdefault(name, []).extend(range(start, start + m))
            start += m
        return {k: np.array(v, dtype=int) for k, v in idx.items()}

    def _make_solver(self, solver: str, user: dict) -> ca.Function:
        base = {"expand": True, "print_time": False, "error_on_fail": False}
        if solver == "ipopt":
            ipopt = {
                "print_level": 0,
                "sb": "yes",
                "tol": 1e-8,
                "constr_viol_tol": 1e-9,
                "max_iter": 200,
                "bound_relax_factor": 0.0,
                "mu_strategy": "adaptive",
                "linear_solver": "mumps",
            }
            ipopt.update(user)
            opts = {**base, "ipopt": ipopt}
        else:
            n, N = self.n, self.N
            # Stage k (k < N) holds x_k and j_k; the last stage holds x_N only.
            ng = self._fatrop_ng()
            fat = {"print_level": 0, "tol": 1e-8, "max_iter": 200, "mu_init": 1e-1}
            fat.update(user)
            opts = {
                **base,
                "structure_detection": "manual",
                "N": N,
                "nx": [3 * n] * (N + 1),
                "nu": [n] * N + [0],
                "ng": ng,
                "fatrop": fat,
            }
        return ca.nlpsol("swing", solver, self.nlp, opts)

    def _fatrop_ng(self) -> list[int]:
        """Path rows per stage: the rows after dynamics block k belong to stage k, the end rows to N."""
        ng = [0] * (self.N + 1)
        stage = 0
        seen_dyn = 0
        for name, m in self.row_names:
            if name == "dynamics":
                seen_dyn += 1
                stage = seen_dyn - 1  # rows after dynamics k belong to stage k
                continue
            if name == "end":
                ng[self.N] += m
            else:
                ng[stage] += m
        return ng

    # ------------------------------------------------------------------ numeric data
    def parameters(
        self,
        q_start: np.ndarray,
        q_end: np.ndarray,
        ground_z: float,
        allowance: float,
        tilt_tol: float,
        clearance_z: float,
        bars: list[tuple[float, float, float]],
        tilt_weight: float = 0.0,
        height_margin: float = 0.0,
        normals_xy: tuple[np.ndarray, np.ndarray] = (np.zeros(2), np.zeros(2)),
    ) -> np.ndarray:
        if len(bars) != self.n_bars:
            raise InvalidInput(f"{len(bars)} terrain bars given to an NLP built for {self.n_bars}")
        flat = []
        for x0, x1, hb in bars:
            flat += [float(np.clip(x0, -INF_X, INF_X)), float(np.clip(x1, -INF_X, INF_X)), float(hb)]
        return np.concatenate(
            [
                q_start,
                q_end,
                [ground_z, allowance, np.cos(tilt_tol), clearance_z, tilt_weight, height_margin],
                np.asarray(normals_xy[0], dtype=float),
                np.asarray(normals_xy[1], dtype=float),
                np.asarray(flat, dtype=float),
            ]
        )

    def bounds(self, duration: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(lbx, ubx, lbg, ubg) for a swing of ``duration`` [s]."""
        n, N = self.n, self.N
        lo = self.chain.lower + POSITION_MARGIN
        hi = self.chain.upper - POSITION_MARGIN
        vmax = SPEED_MARGIN * duration * self.chain.velocity_limit  # tau-speed bound
        if np.any(self.chain.velocity_limit <= 0):
            raise InvalidInput(f"chain joints {self.chain.joint_names} need positive velocity limits in the URDF")
        x_lo = np.concatenate([lo, -vmax, np.full(n, -np.inf)])
        x_hi = np.concatenate([hi, vmax, np.full(n, np.inf)])
        lbx, ubx = [], []
        for _ in range(N):
            lbx += [x_lo, np.full(n, -np.inf)]
            ubx += [x_hi, np.full(n, np.inf)]
        lbx.append(x_lo)
        ubx.append(x_hi)
        sub = {"qlo2": np.tile(lo, 2), "qhi2": np.tile(hi, 2), "vlo": -vmax, "vhi": vmax}
        lbg = np.concatenate([sub[b] if isinstance(b, str) else b for b in self._lbg_template])
        ubg = np.concatenate([sub[b] if isinstance(b, str) else b for b in self._ubg_template])
        return np.concatenate(lbx), np.concatenate(ubx), lbg, ubg

    def pack(self, x: np.ndarray, j: np.ndarray) -> np.ndarray:
        """States (N + 1, 3n) and jerks (N, n) -> the primal vector (stage order)."""
        parts = []
        for k in range(self.N):
            parts += [x[k], j[k]]
        parts.append(x[self.N])
        return np.concatenate(parts)

    def unpack(self, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        n, N = self.n, self.N
        stride = 4 * n
        x = np.empty((N + 1, 3 * n))
        j = np.empty((N, n))
        for k in range(N):
            x[k] = w[k * stride : k * stride + 3 * n]
            j[k] = w[k * stride + 3 * n : (k + 1) * stride]
        x[N] = w[N * stride :]
        return x, j

    def violations(self, w: np.ndarray, p: np.ndarray, lbg: np.ndarray, ubg: np.ndarray) -> dict[str, float]:
        """Worst violation per constraint block at ``w`` (0 when met)."""
        gv = np.asarray(self.g_fun(w, p)).ravel()
        viol = np.maximum(np.maximum(lbg - gv, gv - ubg), 0.0)
        return {name: float(viol[idx].max()) if idx.size else 0.0 for name, idx in self._row_index.items()}

    @interruptible()  # IPOPT stops on Ctrl-C and reports a failure, fatrop ignores it: both raise here
    def solve(
        self,
        p: np.ndarray,
        duration: float,
        w0: np.ndarray,
        lam_g0: np.ndarray | None = None,
        lam_x0: np.ndarray | None = None,
        options: dict | None = None,
    ) -> NLPSolution:
        """Solve from the primal guess ``w0`` (and multipliers, for a warm start)."""
        lbx, ubx, lbg, ubg = self.bounds(duration)
        args = {"x0": w0, "p": p, "lbx": lbx, "ubx": ubx, "lbg": lbg, "ubg": ubg}
        if lam_g0 is not None:
            args["lam_g0"] = lam_g0
        if lam_x0 is not None:
            args["lam_x0"] = lam_x0
        solver = self.solver if options is None else self._variant(options)
        t0 = time.perf_counter()
        res = solver(**args)
        elapsed = time.perf_counter() - t0
        stats = solver.stats()
        w = np.asarray(res["x"]).ravel()
        x, j = self.unpack(w)
        return NLPSolution(
            x=x,
            j=j,
            w=w,
            lam_g=np.asarray(res["lam_g"]).ravel(),
            lam_x=np.asarray(res["lam_x"]).ravel(),
            success=bool(stats.get("success", False)),
            status=str(stats.get("return_status", "")),
            iterations=int(stats.get("iter_count", -1)),
            time_s=elapsed,
            violations=self.violations(w, p, lbg, ubg),
        )

    def _variant(self, options: dict) -> ca.Function:
        """A solver with extra options (cached by their items), e.g. IPOPT's warm-start settings."""
        key = tuple(sorted(options.items()))
        cache = self.__dict__.setdefault("_variants", {})
        if key not in cache:
            cache[key] = self._make_solver(self.solver_name, dict(options))
        return cache[key]
