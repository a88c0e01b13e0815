"""A walk engine steered by a velocity command, replanned online (a receding horizon over the next steps).

:class:`WalkEngine` walks where :meth:`WalkEngine.set_command` ``(vx, vy, yaw_rate)`` [m/s, m/s, rad/s] (in
the walk's own frame: x forward, y left) tells it, one control tick per :meth:`WalkEngine.tick`. At every
touchdown (and when a command starts a walk from rest) it replans:

1. the command it walks is moved towards the one set by at most the acceleration limits per step
   (``max_accel``), then turned into the next steps of a walk command (:func:`footsteps.next_step`): per step
   the frame moves ``vx T`` and turns ``yaw_rate T`` (``T`` = single + double support), sideways
   ``2 vy T`` per pair of steps, each clipped to the ranges that walk (8 cm per step straight; 4 cm, 12 deg
   and the model's side step per pair when combined: :mod:`poppy_ctrl.scenarios.walk`);
2. the preview: ``horizon`` such steps, then a step that closes the stance and a stand, so that the CoM plan
   ends at rest (each replan keeps only the first step: the preview is the robot's way to stop if no new
   command came); the turning double supports fitted so that a level pelvis closes the legs
   (:func:`generator.fit_turning_steps`);
3. the CoM plan of the preview (:func:`com_plan.plan_com`) from the CoM's current position, velocity and
   acceleration (the previous plan's, so the CoM is twice differentiable across replans);
4. the next step's swing path (:class:`~poppy_ctrl.trajopt.world_swing.WorldSwingOptimizer`) and the tick
   targets up to its touchdown (the generator's, with the turning pelvis yaw), which :meth:`tick` feeds to the
   whole-body tracker (:class:`~poppy_ctrl.walking.tracker.WholeBodyTracker`) one at a time.

A zero command (or :meth:`stop`) brings the feet side by side and the CoM to rest over them in double
support; a new command starts again from there. The engine has no multibody correction pass (the offline
generator's second pass needs the whole walk): its ZMP is the pendulum plan's. Units SI; world frame x
forward, y left, z up, ground z = 0.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from poppy_ctrl.exceptions import InvalidInput
from poppy_ctrl.model import params as P
from poppy_ctrl.walking.com_plan import plan_com
from poppy_ctrl.walking.footsteps import (
    OTHER,
    Footstep,
    Phase,
    SolePose,
    Timing,
    next_step,
    place_beside,
    rz,
    support_sequence,
)
from poppy_ctrl.walking.generator import (
    WIDE_TOL,
    GeneratedWalk,
    WalkGenerator,
    WalkSpec,
    _mean_yaw,
    _turning,
    fit_turning_steps,
    nominal_posture,
)
from poppy_ctrl.walking.pelvis_yaw import ClosureSolver, TurningClosure
from poppy_ctrl.walking.tracker import TickTargets, TrackerWeights, WholeBodyTracker

DEFAULT_TIMING = Timing(single=0.6, double=0.3, start=0.8, end=0.8)
STEP_LENGTH = 0.08  # [m] per step, straight ahead or back
COMBINED_LENGTH = 0.04  # [m] per step with a turn or a side step
TURN = math.radians(12.0)  # [rad] per step (the scenario schema's turn_deg range)
LATERAL = {"paper": 0.02, "real": 0.011}  # [m] per pair of steps
MAX_ACCEL = (0.05, 0.02, math.radians(10.0))  # [m/s^2, m/s^2, rad/s^2] default command acceleration limits
FIT_ROUNDS = 2  # plan -> fit rounds per replan (turning steps)
ZERO = 1e-9  # a command component this small is zero
PLANNERS = ("inline", "process")  # where the windows are planned: in tick(), or in a process of their own


@dataclass(frozen=True)
class EngineTick:
    """One control tick: time [s], support phase ("double", "left", "right"), the floating configuration
    ``q`` (nq,) (root position, quaternion x y z w, joints), the joints (nj,) [rad] by ``joint_names``, the
    base pose (7,), the planned CoM (3,) [m] and ZMP (2,) [m], and the tracker's compute time [s]."""

    t: float
    phase: str
    q: np.ndarray
    com: np.ndarray
    zmp: np.ndarray
    compute_s: float

    @property
    def joints(self) -> np.ndarray:
        return self.q[7:]

    @property
    def base(self) -> np.ndarray:
        return self.q[:7]


def _finite(name: str, v) -> float:
    if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
        raise InvalidInput(f"{name} = {v!r} must be a finite number")
    return float(v)


class WalkEngine:
    """Velocity-commanded walking on ``model`` ("paper" or "real"), replanned at every touchdown.

    Args:
        model: the robot model.
        timing: phase durations [s] (``start``: the weight shift before the first step, ``end``: the stand
            after the last).
        clearance: swing sole height at mid-swing [m].
        rate: control rate [Hz].
        horizon: steps previewed by each replan (2-3 is enough: a step's CoM motion depends little on the
            steps after the next two).
        max_accel: the command's acceleration limits (vx, vy, yaw rate) [m/s^2, m/s^2, rad/s^2].
        zmp_margin, zmp_inward: as :class:`~poppy_ctrl.walking.generator.WalkSpec`'s [m].
    """

    def __init__(
        self,
        model: str = "paper",
        timing: Timing | None = None,
        clearance: float = 0.02,
        rate: float = 50.0,
        horizon: int = 3,
        max_accel: tuple[float, float, float] = MAX_ACCEL,
        zmp_margin: float = 0.01,
        zmp_inward: float = 0.01,
        planner: str = "inline",
    ):
        if planner not in PLANNERS:
            raise InvalidInput(f'planner "{planner}" is not one of {list(PLANNERS)}')
        if model not in P.MODELS:
            raise InvalidInput(f'model "{model}" is not one of {list(P.MODELS)}')
        self.timing = DEFAULT_TIMING if timing is None else timing
        for k in ("single", "double", "start", "end"):
            if not _finite(f"timing.{k}", getattr(self.timing, k)) > 0:
                raise InvalidInput(f"timing.{k} = {getattr(self.timing, k)!r} must be > 0 [s]")
        self.rate = _finite("rate", rate)
        if not self.rate > 0:
            raise InvalidInput(f"rate = {rate!r} must be > 0 [Hz]")
        self.dt = 1.0 / self.rate
        for k in ("single", "double", "start", "end"):
            n = getattr(self.timing, k) * self.rate
            if abs(n - round(n)) > 1e-6:
                raise InvalidInput(f"timing.{k} = {getattr(self.timing, k)} s must be a whole number of ticks")
        self.clearance = _finite("clearance", clearance)
        if not isinstance(horizon, int) or isinstance(horizon, bool) or not 1 <= horizon <= 6:
            raise InvalidInput(f"horizon = {horizon!r} must be an integer in [1, 6] (steps)")
        self.horizon = horizon
        if len(max_accel) != 3 or not all(_finite("max_accel", a) > 0 for a in max_accel):
            raise InvalidInput(f"max_accel = {max_accel!r} must be three positive numbers")
        self.max_accel = tuple(float(a) for a in max_accel)
        self.zmp_margin, self.zmp_inward = _finite("zmp_margin", zmp_margin), _finite("zmp_inward", zmp_inward)
        self.model = model
        self.gen = WalkGenerator(model)
        robot = self.robot = self.gen.robot
        g = self.geometry = P.GEOMETRIES[model]
        self.knee = math.radians(20.0)
        posture = nominal_posture(robot, self.knee)
        self.tracker = WholeBodyTracker(robot, self.dt, posture, TrackerWeights())
        self.closure = TurningClosure(ClosureSolver(robot, posture))
        self.half = g.sole_lateral
        self.feet = {"left": SolePose(0.0, self.half, 0.0), "right": SolePose(0.0, -self.half, 0.0)}
        self.start_feet = dict(self.feet)
        self.frame = (0.0, 0.0, 0.0)
        q0 = robot.neutral()
        q0[7:] = posture
        q0[2] = -float(robot.frame_placement(q0, "l_sole").translation[2]) + q0[2]
        self.z = float(pin.centerOfMass(robot.model, robot.model.createData(), q0)[2])
        self.q = self.tracker.settle(q0, self._stand_targets())
        self.com_state = np.zeros((2, 3))  # per axis (c, c', c'')
        self.t = 0.0
        self.target = np.zeros(3)  # the command set (vx, vy, yaw rate)
        self.applied = np.zeros(3)  # the command walked (ramped)
        self.walking = False
        self.next_side = "left"
        self.pending_lateral = 0.0  # a side step's pair: the trailing foot closed in by this much
        self.queue: deque = deque()
        self.steps: list[Footstep] = []  # every footstep walked, in order
        self.touchdowns: list[tuple[float, Footstep]] = []  # (time [s], the footstep) as planned
        self.phases: list[Phase] = []  # the walked support phases (absolute times)
        self.preview: list[Footstep] = []  # the last replan's preview footsteps
        self.last_yaw = 0.0  # [rad] the pelvis yaw target of the last tick queued
        self.plan_t = 0.0  # [s] where the next window planned starts (the planner runs a window ahead)
        self._starts: deque = deque()  # [s] the start of each window queued after the current one
        self._inflight = False  # a window requested from the planner process, not yet received
        self._worker = None
        self.plan_times: list[float] = []  # [s] the compute time of each window planned
        if planner == "process":
            kwargs = {"model": model, "timing": self.timing, "clearance": self.clearance, "rate": self.rate,
                      "horizon": horizon, "max_accel": self.max_accel, "zmp_margin": self.zmp_margin,
                      "zmp_inward": self.zmp_inward}  # fmt: skip
            self._worker = _PlannerProcess(kwargs)

    # ------------------------------------------------------------------ commands
    def set_command(self, vx: float, vy: float, yaw_rate: float) -> None:
        """The velocity to walk at: forward and leftward [m/s], turning [rad/s] (in the walk's frame)."""
        self.target = np.array([_finite("vx", vx), _finite("vy", vy), _finite("yaw_rate", yaw_rate)])

    def stop(self) -> None:
        """Come to rest in double support (a zero command)."""
        self.target = np.zeros(3)

    @property
    def at_rest(self) -> bool:
        """Standing, the CoM at rest, and no walking under way."""
        return not self.walking and not self.queue and not self._inflight

    def close(self) -> None:
        """End the planner process (``planner="process"``); the engine is done."""
        if self._worker is not None:
            self._worker.close()
            self._worker = None

    def __enter__(self) -> WalkEngine:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # ------------------------------------------------------------------ ticks
    def tick(self) -> EngineTick:
        """The next control tick (``1 / rate`` after the previous one).

        The planner runs one window (a step) ahead: when a window starts (a touchdown), the next one is
        planned from the state at its start with the command set then (``planner="process"``: in a process of
        its own while this one ticks; ``"inline"``: in this call). Starting from rest plans in the call."""
        t0 = time.perf_counter()
        if not self.queue:
            self._fill()
        if self._starts and abs(self._starts[0] - self.t) < 1e-9:  # a window starts: plan the next
            self._starts.popleft()
            if self.walking and not self._starts and not self._inflight:
                self._request()
        targets, kind, com, zmp = self.queue.popleft()
        self.q = self.tracker.step(self.q, targets)
        out = EngineTick(self.t, kind, self.q.copy(), com, zmp, 0.0)
        self.t = round((self.t + self.dt) * self.rate) / self.rate
        return EngineTick(out.t, out.phase, out.q, out.com, out.zmp, time.perf_counter() - t0)

    def _fill(self) -> None:
        """The queue ran dry: take the window in flight, or plan one from rest if a command asks, else stand."""
        if self._inflight:
            self._receive()
        elif not self.walking and np.any(self.target):
            self.plan_t = self.t
            self._request()
            if self._inflight:
                self._receive()
        if not self.queue:
            self.plan_t = self.t + self.dt
            self.queue.append(self._stand_tick())

    def _request(self) -> None:
        """Plan the window that starts at ``plan_t`` (inline: now; process: asynchronously)."""
        if self._worker is None:
            n = len(self.queue)
            t0 = time.perf_counter()
            self._replan()
            self.plan_times.append(time.perf_counter() - t0)
            if len(self.queue) > n:
                self._starts.append(round((self.t + n * self.dt) * self.rate) / self.rate)
            return
        self._worker.send((self.target.copy(), self.plan_t))
        self._inflight = True

    def _receive(self) -> None:
        """Queue the window the planner process sent (waiting for it if needed) and take its state."""
        res = self._worker.recv()
        self._inflight = False
        n = len(self.queue)
        for i in range(len(res["kind"])):
            tk = TickTargets(res["l"][i], res["r"][i], tuple(res["contact"][i]), res["com"][i], res["pelvis"][i])
            self.queue.append((tk, res["kind"][i], res["com"][i], res["zmp"][i]))
        if len(self.queue) > n:
            self._starts.append(round((self.t + n * self.dt) * self.rate) / self.rate)
        self.phases.extend(res["phases"])
        self.touchdowns.extend(res["touchdowns"])
        self.steps.extend(s for _, s in res["touchdowns"])
        for k in ("feet", "com_state", "walking", "preview", "plan_t", "applied"):
            setattr(self, k, res[k])
        self.plan_times.append(res["plan_s"])

    def _stand_targets(self) -> TickTargets:
        left, right = self.feet["left"], self.feet["right"]
        mid = np.array([(left.x + right.x) / 2, (left.y + right.y) / 2, self.z])
        return TickTargets(left.homogeneous(), right.homogeneous(), (True, True), mid,
                           rz(_mean_yaw(left.yaw, right.yaw)))  # fmt: skip

    def _ramp(self) -> None:
        """Move the walked command towards the set one by at most the acceleration limits over one step."""
        period = self.timing.single + self.timing.double
        step = np.array(self.max_accel) * period
        self.applied = self.applied + np.clip(self.target - self.applied, -step, step)
        self.applied[np.abs(self.applied) < ZERO] = 0.0

    def _step_of(self, cmd: np.ndarray) -> tuple[float, float, float]:
        """(length [m], turn [rad], lateral per pair [m]) of one step at command ``cmd``, clipped to the ranges."""
        period = self.timing.single + self.timing.double
        turn = float(np.clip(cmd[2] * period, -TURN, TURN))
        lateral_max = LATERAL[self.model]
        lateral = float(np.clip(2 * cmd[1] * period, -lateral_max, lateral_max))
        lim = COMBINED_LENGTH if (abs(turn) > ZERO or abs(lateral) > ZERO) else STEP_LENGTH
        return float(np.clip(cmd[0] * period, -lim, lim)), turn, lateral

    def _preview_steps(self) -> tuple[list[Footstep], list[tuple], float]:
        """The preview's footsteps (``horizon`` steps at the walked command, then one closing the stance), the
        walk frames after each, and the first step's pair lateral (a side step's state)."""
        frame, side, pending = self.frame, self.next_side, self.pending_lateral
        length, turn, lateral = self._step_of(self.applied)
        stopping = not np.any(self.applied)
        n = 0 if stopping else self.horizon
        steps, frames, first_pending = [], [], pending
        for k in range(n + 1):
            closing = k == n
            lat, trailing = 0.0, side
            if not closing:
                if pending != 0.0:  # the pair's leading foot: open out by what the trailing foot closed
                    lat, trailing, pending = pending, OTHER[side], 0.0
                elif lateral != 0.0 and side == ("right" if lateral > 0 else "left"):
                    lat, trailing, pending = lateral, side, lateral
            elif pending != 0.0:  # closing after a trailing foot closed in: open out again
                lat, trailing, pending = pending, OTHER[side], 0.0
            frame, pose = next_step(frame, side, 0.0 if closing else length, 0.0 if closing else turn, lat,
                                    trailing, self.half, closing=closing)  # fmt: skip
            if closing:  # side by side with the other foot's footstep, at the stance width
                other = steps[-1].pose if steps else self.feet[OTHER[side]]
                pose = place_beside((*_frame_of(other, OTHER[side], self.half),), side, self.half)
                frame = _frame_of(other, OTHER[side], self.half)
            steps.append(Footstep(side, pose))
            frames.append(frame)
            if k == 0:
                first_pending = pending
            side = OTHER[side]
        return steps, frames, first_pending

    def _replan(self) -> None:
        self._ramp()
        feet_together = _beside(self.feet["left"], self.feet["right"], self.half)
        if not self.walking and not (np.any(self.applied) and feet_together):  # at rest, asked for nothing
            self.queue.append(self._stand_tick())
            return
        tm = self.timing
        first_double = tm.double if self.walking else tm.start
        steps, frames, first_pending = self._preview_steps()
        left, right = self.feet["left"], self.feet["right"]
        timing = Timing(tm.single, tm.double, first_double, tm.end)
        phases = support_sequence(left, right, steps, timing)
        g = self.geometry

        def plan_of(ph):
            end = ph[-1]
            c_end = np.array([(end.left.x + end.right.x) / 2, (end.left.y + end.right.y) / 2])
            return plan_com(ph, self.z, g.foot_length, g.foot_width, self.zmp_margin, self.com_state, c_end,
                            zmp_inward=self.zmp_inward)  # fmt: skip

        raw_first = steps[0].pose
        turning = _turning(phases)
        if turning:
            for _ in range(FIT_ROUNDS):
                plan = plan_of(phases)

                def times_of(ph):
                    return (
                        np.arange(math.ceil(ph.t0 * self.rate - 1e-9), math.floor(ph.t1 * self.rate + 1e-9) + 1)
                        * self.dt
                    )

                steps, shift = fit_turning_steps(self.closure, phases, steps, lambda t, p=plan: p.com(t)[:, :2],
                                                 times_of)  # fmt: skip
                phases = support_sequence(left, right, steps, timing)
                if shift <= 0.05e-3:
                    break
        plan = plan_of(phases)
        self.preview = steps
        # The ticks of the first double support and the first step's swing, up to its touchdown.
        ss = phases[1]
        path = self.gen.swing.plan(
            (ss.left.x, ss.left.y, ss.left.yaw) if ss.swing_side == "left" else (ss.right.x, ss.right.y, ss.right.yaw),
            (ss.swing_to.x, ss.swing_to.y, ss.swing_to.yaw), ss.duration, self.clearance + 1e-3,
        )  # fmt: skip
        n = round(ss.t1 * self.rate)
        # The targets up to the end of the next double support (the swing's pelvis yaw blends towards its
        # yaw), of which the ticks up to the touchdown are queued.
        times = np.arange(round(phases[2].t1 * self.rate) + 1) * self.dt
        ticks = WalkGenerator._targets(times, phases, {1: path})
        narrow = any(p.kind == "double" and self.closure.excess(p.left, p.right, 0.0) < -WIDE_TOL for p in phases[:3])
        if turning or narrow:  # the pelvis yaw that closes the legs (side steps: their narrow double supports)
            ticks = WalkGenerator._turning_ticks(ticks, times, phases, self.closure, plan, self.last_yaw)
        ticks, times = ticks[:n], times[:n]
        R = ticks[-1].pelvis_rotation  # the next replan's double support continues this yaw
        self.last_yaw = math.atan2(R[1, 0], R[0, 0])
        com = plan.com(times)
        zmp = plan.zmp(times)
        for i, tk in enumerate(ticks):
            kind = ss.kind if ss.t0 + 1e-9 < times[i] < ss.t1 - 1e-9 else "double"
            self.queue.append((TickTargets(tk.left_sole, tk.right_sole, tk.contact, com[i], tk.pelvis_rotation),
                               kind, com[i], zmp[i]))  # fmt: skip
        # The state after this step's touchdown: the next replan starts there.
        t_r = self.plan_t
        self.plan_t = t_r + n * self.dt
        self.phases.extend(Phase(p.kind, p.t0 + t_r, p.t1 + t_r, p.left, p.right, p.swing_to) for p in phases[:2])
        c, v, a = plan.at(np.array([ss.t1]))
        self.com_state = np.column_stack([c[0], v[0], a[0]])
        step = steps[0]
        self.feet[step.side] = step.pose
        self.steps.append(step)
        self.touchdowns.append((t_r + ss.t1, step))
        # The frame moves with the first step's fit, so that the next steps keep their places beside it.
        fx, fy, fyaw = frames[0]
        self.frame = (fx + step.pose.x - raw_first.x, fy + step.pose.y - raw_first.y, fyaw)
        self.pending_lateral = first_pending
        self.next_side = OTHER[step.side]
        closing = len(steps) == 1
        self.walking = True
        if closing:  # the closing step: then the stand, the CoM coming to rest, and the engine at rest
            end = phases[-1]
            n_end = round(end.duration * self.rate)
            t_end = ss.t1 + np.arange(n_end) * self.dt
            com_e, zmp_e = plan.com(t_end), plan.zmp(t_end)
            stand = self._stand_targets()
            for i in range(n_end):
                tk = TickTargets(stand.left_sole, stand.right_sole, (True, True), com_e[i], stand.pelvis_rotation)
                self.queue.append((tk, "double", com_e[i], zmp_e[i]))
            self.phases.append(Phase("double", end.t0 + t_r, end.t1 + t_r, end.left, end.right))
            self.plan_t = t_r + ss.t1 + n_end * self.dt
            c, v, a = plan.at(np.array([end.t1]))
            self.com_state = np.column_stack([c[0], np.zeros(2), np.zeros(2)])
            self.walking = False

    def _stand_tick(self):
        tk = self._stand_targets()
        com = np.array([*self.com_state[:, 0], self.z])
        self.phases.append(Phase("double", self.t, self.t + self.dt, self.feet["left"], self.feet["right"]))
        return tk, "double", com, com[:2].copy()

    # ------------------------------------------------------------------ the walk as a whole
    def walk(self, ticks: list[EngineTick], name: str = "engine") -> GeneratedWalk:
        """The ticks as a :class:`GeneratedWalk` (checked like a scenario walk: :func:`checked.check_generated`)."""
        if not ticks:
            raise InvalidInput("no ticks: call tick() at least once")
        spec = WalkSpec(self.start_feet["left"], self.start_feet["right"], tuple(s for _, s in self.touchdowns),
                        self.timing, clearance=self.clearance, rate=self.rate, model=self.model,
                        zmp_margin=self.zmp_margin, zmp_inward=self.zmp_inward, knee=self.knee)  # fmt: skip
        t = np.array([tk.t for tk in ticks])
        phases = _merge_phases(self.phases, float(t[-1]))
        return GeneratedWalk(
            self.robot, spec, t, np.array([tk.phase for tk in ticks]), np.array([tk.q for tk in ticks]),
            np.array([tk.zmp for tk in ticks]), np.array([tk.com for tk in ticks]), phases,
            {"total": float(sum(tk.compute_s for tk in ticks))},
        )  # fmt: skip


def _planner_main(conn, kwargs: dict) -> None:
    """The planner process: an inline engine that only plans, one window per request."""
    engine = WalkEngine(**kwargs)
    while True:
        msg = conn.recv()
        if msg is None:
            break
        engine.target, engine.plan_t = msg
        n_ph, n_td = len(engine.phases), len(engine.touchdowns)
        engine.queue.clear()
        t0 = time.perf_counter()
        engine._replan()
        plan_s = time.perf_counter() - t0
        entries = list(engine.queue)
        engine.queue.clear()
        conn.send({
            "l": np.array([e[0].left_sole for e in entries]), "r": np.array([e[0].right_sole for e in entries]),
            "contact": np.array([e[0].contact for e in entries]),
            "pelvis": np.array([e[0].pelvis_rotation for e in entries]),
            "com": np.array([e[2] for e in entries]), "zmp": np.array([e[3] for e in entries]),
            "kind": [e[1] for e in entries], "phases": engine.phases[n_ph:], "touchdowns": engine.touchdowns[n_td:],
            "feet": dict(engine.feet), "com_state": engine.com_state.copy(), "walking": engine.walking,
            "preview": list(engine.preview), "plan_t": engine.plan_t, "applied": engine.applied.copy(),
            "plan_s": plan_s,
        })  # fmt: skip


class _PlannerProcess:
    """A planner in a process of its own (spawned: nothing shared but the pipe), so that planning a window
    never holds up a tick."""

    def __init__(self, kwargs: dict):
        import multiprocessing as mp

        ctx = mp.get_context("spawn")
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_planner_main, args=(child, kwargs), daemon=True)
        self.proc.start()
        child.close()

    def send(self, msg) -> None:
        self.conn.send(msg)

    def recv(self):
        try:
            return self.conn.recv()
        except EOFError:
            raise InvalidInput(f"the walk engine's planner process ended (exit code {self.proc.exitcode})") from None

    def close(self) -> None:
        try:
            self.conn.send(None)
        except (BrokenPipeError, OSError):
            pass
        self.proc.join(timeout=5)
        if self.proc.is_alive():
            self.proc.terminate()
            self.proc.join()


def _frame_of(pose: SolePose, side: str, half: float) -> tuple[float, float, float]:
    """The walk frame that has the ``side`` sole at ``pose`` beside it."""
    s = 1.0 if side == "left" else -1.0
    return pose.x + math.sin(pose.yaw) * s * half, pose.y - math.cos(pose.yaw) * s * half, pose.yaw


def _beside(left: SolePose, right: SolePose, half: float) -> bool:
    """Whether the soles stand side by side at the stance width (parallel)."""
    if abs(math.remainder(left.yaw - right.yaw, 2 * math.pi)) > 1e-9:
        return False
    fl, fr = _frame_of(left, "left", half), _frame_of(right, "right", half)
    return math.hypot(fl[0] - fr[0], fl[1] - fr[1]) < 1e-9


def _merge_phases(phases: list[Phase], t_last: float) -> list[Phase]:
    """Consecutive double supports on the same feet merged into one, the list cut at ``t_last``."""
    out: list[Phase] = []
    for p in phases:
        if p.t0 > t_last + 1e-9:
            break
        if (
            out
            and p.kind == "double"
            and out[-1].kind == "double"
            and out[-1].left == p.left
            and out[-1].right == p.right
        ):
            out[-1] = Phase("double", out[-1].t0, p.t1, p.left, p.right)
        else:
            out.append(p)
    last = out[-1]
    if last.t1 > t_last:
        out[-1] = Phase(last.kind, last.t0, max(t_last, last.t0), last.left, last.right, last.swing_to)
    return out


def parse_commands(text: str) -> list[tuple[float, float, float, float]]:
    """``"T:VX,VY,YAW_RATE;..."`` (T [s], VX VY [m/s], yaw rate [deg/s]) as ``(t, vx, vy, yaw_rate [rad/s])``,
    times strictly increasing from 0."""
    out = []
    for i, item in enumerate(p for p in text.split(";") if p.strip()):
        try:
            t_s, rest = item.split(":")
            vals = [float(v) for v in rest.split(",")]
            t = float(t_s)
        except ValueError:
            raise InvalidInput(f'--command item {i + 1} "{item}" must be T:VX,VY,YAW_RATE (numbers)') from None
        if len(vals) != 3 or not all(math.isfinite(v) for v in (t, *vals)):
            raise InvalidInput(f'--command item {i + 1} "{item}" must be T:VX,VY,YAW_RATE (three finite numbers)')
        if out and t <= out[-1][0]:
            raise InvalidInput(f"--command times must increase: {t} s after {out[-1][0]} s")
        if t < 0:
            raise InvalidInput(f"--command time {t} s must be >= 0")
        out.append((t, vals[0], vals[1], math.radians(vals[2])))
    if not out:
        raise InvalidInput('--command is empty: give "T:VX,VY,YAW_RATE;..."')
    return out


def run_commands(engine: WalkEngine, commands, duration: float, realtime: bool = False) -> list[EngineTick]:
    """Tick ``engine`` for ``duration`` [s] with the timed ``commands`` (:func:`parse_commands`), then stop it
    and tick on until it rests in double support. Returns every tick. ``realtime``: one tick per control
    period of the wall clock, as a robot's loop calls it (a planner process then plans while the loop
    waits, and a tick's compute time shows what the loop would wait for)."""
    clock = time.perf_counter()

    def pace():
        nonlocal clock
        if realtime:
            clock += engine.dt
            time.sleep(max(0.0, clock - time.perf_counter()))

    duration = _finite("duration", duration)
    if not duration > 0:
        raise InvalidInput(f"duration = {duration!r} must be > 0 [s]")
    ticks, k = [], 0
    while engine.t < duration - 1e-9:
        while k < len(commands) and commands[k][0] <= engine.t + 1e-9:
            engine.set_command(*commands[k][1:])
            k += 1
        ticks.append(engine.tick())
        pace()
    engine.stop()
    limit = engine.t + 60.0
    while not engine.at_rest and engine.t < limit:
        ticks.append(engine.tick())
        pace()
    ticks.append(engine.tick())  # one standing tick: at rest
    return ticks


__all__ = ["EngineTick", "WalkEngine", "parse_commands", "run_commands"]
