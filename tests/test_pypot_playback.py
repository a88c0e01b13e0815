"""Every Move the project writes, loaded with pypot's ``Move.load`` and played by pypot's ``MovePlayer`` on
``PoppyHumanoid(simulator='dummy')``: the goal positions pypot sends equal the file's, interpolated.

What is compared. The player's ``update`` (pypot's own code) looks up the file at its elapsed time and requests
goals from its sandboxed motors; pypot's primitive manager forwards them to the robot's motors in its own thread.
A recording subclass freezes the elapsed time during each update (so the time the player looked up is known) and
records (a) the goals the player requested, compared with our own linear interpolation of the file's keys at
that time, and (b) the goals on the robot's motors at the start of the update, each of which (motor by motor)
must be what the player requested for that motor at some earlier update (or the start pose). Both within
GOAL_TOL.

The dummy robot counts as a simulator, so poppy-humanoid flips r_knee_y, abs_x and bust_x (its V-REP fix:
``direct`` negated, ``offset`` negated). pypot applies the same (flipped) orientation when a goal is written and
when it is read, so goals read back in user degrees equal the file's on every motor, flipped or not: this test
checks the file format and the player, not joint directions (which the model tests check against the robot).
The flip shows only in the raw register; test_raw_goals_follow_the_configuration_except_the_flipped_motors checks
exactly that, from poppy-humanoid's configuration file.
"""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np
import pytest

REASON = "pypot / poppy-humanoid not installed: they come with the `robot` extra (make venv, scripts/bootstrap.sh)"
pypot_move = pytest.importorskip("pypot.primitive.move", reason=REASON)
poppy_humanoid = pytest.importorskip("poppy_humanoid", reason=REASON)

from poppy_ctrl.cli import main  # noqa: E402
from poppy_ctrl.model.params import REAL_MOTOR_CONFIG  # noqa: E402
from poppy_ctrl.robot_io.pypot_move import STAND_POSE_DEG  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
GOAL_TOL = 0.01  # [deg] pypot's goals vs the file's interpolated values
REACH_TOL = 0.01  # [deg] the dummy's present position at the start pose before playing
MIN_UPDATES = 5  # player updates inside the move that must be compared (50 Hz nominal; the machine may be busy)
WAIT_S = 20.0  # [s] bound on every wait (a move plus pypot's start-up)
FLIPPED = ("r_knee_y", "abs_x", "bust_x")  # poppy-humanoid's vrep_hack, applied to simulated robots


def _swing_cli(out: Path, name: str, *extra: str) -> Path:
    move = out / f"{name}.json"
    assert main(["swing", "--out", str(out / f"{name}.csv"), "--pypot", str(move), *extra]) == 0, name
    return move


@pytest.fixture(scope="module")
def moves(tmp_path_factory) -> dict[str, Path]:
    """Every kind of Move the project writes: the swing CLI's and experiments/swing_example.py's."""
    import importlib.util

    out = tmp_path_factory.mktemp("moves")
    found = {
        "cli_default": _swing_cli(out, "cli_default"),
        "cli_right": _swing_cli(out, "cli_right", "--side", "right"),
        "cli_real": _swing_cli(out, "cli_real", "--model", "real"),
        "cli_stand": _swing_cli(out, "cli_stand", "--lead-in", "stand"),
        "cli_stance_right": _swing_cli(out, "cli_stance_right", "--side", "right", "--lead-in", "stance"),
    }
    spec = importlib.util.spec_from_file_location("swing_example", REPO / "experiments" / "swing_example.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    example = out / "swing_example"
    assert module.main(["--out", str(example)]) == 0
    for side in ("left", "right"):
        for suffix in ("move", "from_stand_move"):
            found[f"example_{side}_{suffix}"] = example / f"swing_{side}_{suffix}.json"
    # Walks: the walk CLI's Moves (with and without a lead-in) and experiments/walk_example.py's.
    for name, scenario, extra in (
        ("walk_in_place_paper", "walk_in_place_paper", ()),
        ("walk_in_place_real_stand", "walk_in_place_real", ("--lead-in", "stand")),
    ):
        move = out / f"{name}.json"
        argv = [
            "walk",
            str(REPO / "tasks" / f"{scenario}.toml"),
            "--out",
            str(out / f"{name}.csv"),
            "--move",
            str(move),
        ]
        assert main([*argv, *extra]) == 0, name
        found[name] = move
    spec = importlib.util.spec_from_file_location("walk_example", REPO / "experiments" / "walk_example.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    walks = out / "walk_example"
    assert module.main(["--out", str(walks)]) == 0
    for model in ("paper", "real"):
        found[f"walk_example_{model}"] = walks / f"walk_{model}_move.json"
    return found


@pytest.fixture(scope="module")
def robot():
    r = poppy_humanoid.PoppyHumanoid(simulator="dummy")
    yield r
    r.close()


def _wait(predicate, what: str) -> None:
    end = time.monotonic() + WAIT_S
    while not predicate():
        if time.monotonic() > end:
            raise AssertionError(f"timed out after {WAIT_S} s waiting for {what}")
        time.sleep(0.01)


def _put_at(robot, pose: dict[str, float]) -> None:
    """The dummy robot at ``pose`` [deg], speed limits lifted (what the start file asks the user to do)."""
    robot.power_up()  # moving_speed 0 (no limit) on every motor
    for name, v in pose.items():
        getattr(robot, name).goal_position = v
    _wait(lambda: all(abs(getattr(robot, n).present_position - v) <= REACH_TOL for n, v in pose.items()), "the pose")


def _file_interpolation(data: dict):
    """Our own reading of the file: joint -> (key times [s], angles [deg]) for linear interpolation."""
    keys = sorted(data["positions"], key=float)
    t = np.array([float(k) for k in keys])
    joints = list(data["positions"][keys[0]])
    return t, {j: np.array([data["positions"][k][j][0] for k in keys]) for j in joints}


def _recording_player(robot, move, joints):
    from pypot.primitive.move import MovePlayer

    class RecordingPlayer(MovePlayer):
        """pypot's MovePlayer; each update runs at a frozen elapsed time and is recorded."""

        frozen = None

        @property
        def elapsed_time(self):
            return self.frozen if self.frozen is not None else time.time() - self.t0

        def setup(self):
            super().setup()
            # MovePlayer's start catch-up: goto_position requests a moving_speed on every motor it sends
            self.catch_up = sorted(n for n in joints if "moving_speed" in getattr(self.robot, n)._to_set)
            self.log = []

        def update(self):
            with self.being_synced:  # the primitive manager's lock: no forwarding half-way through the motors
                on_robot = {n: float(getattr(self.robot._robot, n).goal_position) for n in joints}
            self.frozen = time.time() - self.t0
            super().update()
            requested = {n: float(getattr(self.robot, n)._to_set["goal_position"]) for n in joints}
            self.log.append((self.frozen, requested, on_robot))
            self.frozen = None

    return RecordingPlayer(robot, move)


def play(robot, path: Path, start: dict[str, float] | None = None, put: bool = True):
    """Load ``path`` with pypot, put the robot at ``start`` (default: the start file's pose; ``put=False``: leave
    it where it is), play it to the end.

    Returns (player, file data, start info)."""
    from pypot.primitive.move import Move

    with path.open() as f:
        move = Move.load(f)
    data = json.loads(path.read_text())
    info = json.loads(path.with_name(path.name[: -len(".json")] + ".start.json").read_text())
    joints = list(data["positions"]["0.0"])
    if put:
        _put_at(robot, info["start_pose_deg"] if start is None else start)
    player = _recording_player(robot, move, joints)
    player.start()
    _finish(robot, player, path.name)
    return player, data, info


def _finish(robot, primitive, what: str) -> None:
    """Wait (bounded) until ``primitive``'s thread has ended and the primitive manager has dropped it: until
    then the manager still forwards its last requests (and adds them to the next primitive's)."""
    _wait(lambda: not primitive._thread.is_alive(), f"{what} to finish")
    _wait(lambda: primitive not in robot._primitive_manager.primitives, f"{what} to leave the primitive manager")


def test_dummy_robot_plays_every_move_with_the_files_goals(robot, moves):
    worst = 0.0
    for name, path in moves.items():
        player, data, info = play(robot, path)
        assert player.catch_up == [], f"{name}: from its documented start pose MovePlayer must not catch up"
        t_keys, columns = _file_interpolation(data)
        # MovePlayer plays len(keys) / framerate s; an update after that only stops it (and requests nothing)
        inside = [(t, req, rob) for t, req, rob in player.log if t < len(t_keys) / data["framerate"]]
        assert len(inside) >= MIN_UPDATES, f"{name}: only {len(inside)} player updates inside the move"
        history = [dict(info["start_pose_deg"])]
        for t, requested, on_robot in inside:
            expected = {j: float(np.interp(t, t_keys, col)) for j, col in columns.items()}
            dev = max(abs(requested[j] - expected[j]) for j in columns)
            worst = max(worst, dev)
            assert dev <= GOAL_TOL, f"{name}: pypot's goal at t = {t:.3f} s is {dev:.4f} deg from the file"
            for j in columns:  # per motor: the manager may forward one update's goals over two of its cycles
                forwarded = min(abs(on_robot[j] - h[j]) for h in history)
                assert forwarded <= GOAL_TOL, f"{name}: {j}'s goal at t = {t:.3f} s is none the player requested"
            history.append(requested)
        last = {j: float(getattr(robot, j).goal_position) for j in columns}
        final = {j: col[-1] for j, col in columns.items()}
        assert max(abs(last[j] - final[j]) for j in columns) <= GOAL_TOL, f"{name}: the move ends at its last frame"
    print(f"largest |pypot goal - file| over every Move: {worst:.2e} deg")


def test_from_another_pose_the_player_catches_up_at_its_start_speed(robot, moves):
    # the check above can fail: the default swing (knees ~45 deg) played from the stand pose (knees 0 deg)
    player, _, _ = play(robot, moves["cli_default"], start=dict(STAND_POSE_DEG))
    assert {"l_knee_y", "r_knee_y", "l_hip_y", "r_hip_y"} <= set(player.catch_up), player.catch_up


def test_pypot_stand_position_is_the_first_frame_of_a_stand_lead_in(robot, moves):
    data = json.loads(moves["cli_stand"].read_text())
    first = data["positions"]["0.0"]
    _put_at(robot, {j: 10.0 for j in first})  # somewhere else first
    robot.stand_position.start()
    _finish(robot, robot.stand_position, "stand_position")
    for j, (deg, _) in first.items():
        goal = float(getattr(robot, j).goal_position)
        assert abs(goal - deg) <= GOAL_TOL, f"{j}: stand_position leaves {goal} deg, the file starts at {deg} deg"
    assert abs(float(robot.abs_x.goal_position) - STAND_POSE_DEG["abs_x"]) <= GOAL_TOL
    # stand_position's own power_up() is undone by its primitive's last goto speeds (the manager forwards them
    # until the primitive ends), so a speed limit stays set: the start file says to call power_up() after it
    limited = sorted(j for j in first if getattr(robot, j).moving_speed != 0)
    assert "l_hip_x" in limited, f"pypot's stand_position no longer leaves speed limits ({limited}): update the docs"
    robot.power_up()
    _wait(lambda: all(getattr(robot, j).moving_speed == 0 for j in first), "power_up")
    player, data, _ = play(robot, moves["cli_stand"], put=False)
    assert player.catch_up == [], "from pypot's stand pose a stand lead-in starts without MovePlayer's catch-up"
    final = data["positions"][max(data["positions"], key=float)]
    for j, (deg, _) in final.items():
        assert abs(float(getattr(robot, j).goal_position) - deg) <= GOAL_TOL, f"{j}: the move ends at its last frame"


def test_raw_goals_follow_the_configuration_except_the_flipped_motors(robot):
    path = Path(poppy_humanoid.__file__).parent / "configuration" / "poppy_humanoid.json"
    config = json.loads(path.read_text())["motors"]
    pose = {j: 7.0 for j in REAL_MOTOR_CONFIG}
    _put_at(robot, pose)
    for j, cfg in REAL_MOTOR_CONFIG.items():
        c = config[j]
        assert (c["orientation"], float(c["offset"]), tuple(map(float, c["angle_limit"]))) == (
            cfg.orientation,
            cfg.offset,
            cfg.angle_limit,
        ), f"{j}: REAL_MOTOR_CONFIG differs from poppy-humanoid's configuration"
        s = 1.0 if cfg.orientation == "direct" else -1.0
        raw_real = s * (pose[j] + cfg.offset)  # what the real robot's motor would be sent (pypot's rule)
        raw_dummy = getattr(robot, j).__dict__["goal_position"]
        if j in FLIPPED:
            assert math.isclose(raw_dummy, -s * (pose[j] - cfg.offset), abs_tol=1e-9), j
        else:
            assert math.isclose(raw_dummy, raw_real, abs_tol=1e-9), j
        assert math.isclose(float(getattr(robot, j).goal_position), pose[j], abs_tol=1e-9), f"{j}: user goal"
