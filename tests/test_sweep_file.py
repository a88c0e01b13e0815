"""Sweep files: the loader's checks (each test breaks exactly one rule), point enumeration, the CLI's refusals
(exit 2, one line, nothing written) and the results journal."""

from __future__ import annotations

import textwrap
from pathlib import Path

import pytest
from sweep_fixtures import WALK

from poppy_ctrl.cli import main
from poppy_ctrl.scenarios.kinds import KINDS, TaskFileError, file_kind, load_any
from poppy_ctrl.scenarios.sweep import LARGE, load_sweep, with_walk_values
from poppy_ctrl.sweep.results import ResultsWriter, columns, csv_path, read_rows
from poppy_ctrl.sweep.runner import check_output

ROOT = Path(__file__).resolve().parents[1]
TASKS = ROOT / "tasks"


SWEEP = """
kind = "sweep"
schema = 1
name = "tiny"
base = "walk.toml"
[[parameter]]
name = "walk.length"
values = [0.0, 0.02]
[[parameter]]
name = "timing.single"
range = [0.4, 0.6]
count = 3
[simulate]
loop = "closed"
p_gain = 128
hold = 0.2
[pushes]
directions = ["forward"]
"""


def write(tmp_path: Path, sweep: str = SWEEP, walk: str = WALK) -> Path:
    (tmp_path / "walk.toml").write_text(textwrap.dedent(walk))
    path = tmp_path / "sweep.toml"
    path.write_text(textwrap.dedent(sweep))
    return path


def test_registered_kind(tmp_path):
    path = write(tmp_path)
    assert KINDS["sweep"] == "poppy_ctrl.scenarios.sweep:load_sweep"
    assert file_kind(path) == "sweep"
    assert load_any(path).name == "tiny"


def test_points_are_the_grid_product_in_file_order(tmp_path):
    s = load_sweep(write(tmp_path))
    assert s.size == 6
    pts = [v for _, v in s.points()]
    assert pts[0] == {"walk.length": 0.0, "timing.single": 0.4}
    assert pts[1] == {"walk.length": 0.0, "timing.single": 0.5}
    assert pts[5] == {"walk.length": 0.02, "timing.single": 0.6}
    assert len({tuple(p.values()) for p in pts}) == 6
    assert len({s.point_seed(i) for i in range(s.size)}) == 6


def test_random_samples_depend_on_the_seed_only(tmp_path):
    text = SWEEP.replace("range = [0.4, 0.6]\ncount = 3", "uniform = [0.4, 0.6]")
    text = text.replace('base = "walk.toml"', 'base = "walk.toml"\nsamples = 4\nseed = 7')
    s = load_sweep(write(tmp_path, text))
    assert s.size == 8
    again = load_sweep(write(tmp_path, text))
    assert [s.point(i) for i in range(8)] == [again.point(i) for i in range(8)]
    singles = [s.point(i)["timing.single"] for i in range(4)]
    assert len(set(singles)) == 4 and all(0.4 <= v <= 0.6 for v in singles)
    assert [s.point(i + 4)["timing.single"] for i in range(4)] == singles  # the same draws at each grid value
    other = load_sweep(write(tmp_path, text.replace("seed = 7", "seed = 8")))
    assert other.point(0)["timing.single"] != singles[0]


def test_walk_values_replace_the_base_keys(tmp_path):
    s = load_sweep(write(tmp_path))
    data = with_walk_values(s.base, {"walk.length": 0.03, "timing.double": 0.25, "simulate.p_gain": 64.0})
    assert data["walk"]["length"] == 0.03 and data["timing"]["double"] == 0.25
    assert s.base["walk"]["length"] == 0.02  # the base is not changed
    assert "simulate" not in data


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (("walk.length", "walk.stride"), "walk.stride"),  # unknown parameter
        (("values = [0.0, 0.02]", "values = []"), "non-empty"),  # empty grid
        (("values = [0.0, 0.02]", "values = [0.0, 0.0]"), "repeats"),
        (("count = 3", "count = 0"), "count"),
        (("count = 3\n", ""), "count"),  # a range without count
        (("values = [0.0, 0.02]", "values = [0.0, 0.5]"), "refused by the base walk"),  # outside the walk's range
        (('base = "walk.toml"', 'base = "missing.toml"'), "base"),
        (('kind = "sweep"', 'kind = "walk"'), "kind"),
        (("schema = 1", "schema = 2"), "schema"),
        (('loop = "closed"', 'loop = "half"'), "simulate.loop"),
        (("p_gain = 128", "p_gain = 300"), "simulate.p_gain"),
        (("p_gain = 128", "p_gain = 100.5"), "simulate.p_gain"),  # the register is an integer
        (('directions = ["forward"]', 'directions = ["up"]'), "pushes.directions"),
        (("[pushes]", "[pushes]\nmode = 'max'"), "pushes.mode"),
        (("[simulate]", "[simulate]\nservo = 'bam'"), "simulate.servo"),  # unknown key
        (("[simulate]", "[simulate]\nimu = 1"), "simulate.imu"),  # not a boolean
        (("[simulate]", "[simulate]\nimu = true\nstate = 'exact'"), "simulate.imu"),  # the exact state reads no IMU
        (('loop = "closed"', 'loop = "open"\nimu = true'), "simulate.imu"),  # nor does the open loop
        (('name = "tiny"', 'name = "tiny"\nsamples = 3'), "uniform"),  # samples without a uniform parameter
    ],
)
def test_bad_files_name_the_key(tmp_path, edit, message):
    old, new = edit
    assert old in SWEEP
    with pytest.raises(TaskFileError, match=message.replace(".", r"\.")):
        load_sweep(write(tmp_path, SWEEP.replace(old, new, 1)))


def test_uniform_without_samples(tmp_path):
    with pytest.raises(TaskFileError, match="samples"):
        load_sweep(write(tmp_path, SWEEP.replace("range = [0.4, 0.6]\ncount = 3", "uniform = [0.4, 0.6]")))


def _cli(tmp_path, capsys, sweep_text, *extra):
    path = write(tmp_path, sweep_text)
    out = tmp_path / "res.parquet"
    code = main(["sweep", str(path), "--out", str(out), "--workers", "1", "--no-progress", *extra])
    err = capsys.readouterr().err
    written = sorted(p.name for p in tmp_path.iterdir() if p.name.startswith("res"))
    return code, err, written


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (("walk.length", "walk.stride"), "walk.stride"),
        (("values = [0.0, 0.02]", "values = []"), "non-empty"),
    ],
)
def test_cli_bad_file_exits_2_one_line_nothing_written(tmp_path, capsys, edit, message):
    code, err, written = _cli(tmp_path, capsys, SWEEP.replace(*edit))
    assert code == 2
    assert err.count("\n") == 1 and message in err and err.startswith("poppy-ctrl sweep: error:")
    assert written == []


def test_cli_a_billion_points_needs_yes(tmp_path, capsys):
    big = SWEEP.replace("values = [0.0, 0.02]", "range = [0.0, 0.02]\ncount = 1000000").replace(
        "count = 3", "count = 1000"
    )
    assert load_sweep(write(tmp_path, big)).size == 10**9 > LARGE
    code, err, written = _cli(tmp_path, capsys, big)
    assert code == 2 and err.count("\n") == 1 and "--yes" in err and "1e+09 points" in err
    assert written == []


def test_cli_refuses_an_existing_output_without_resume(tmp_path, capsys):
    (tmp_path / "res.csv").write_text("point\n")
    code, err, _ = _cli(tmp_path, capsys, SWEEP)
    assert code == 2 and "--resume" in err and err.count("\n") == 1
    assert (tmp_path / "res.csv").read_text() == "point\n"


def test_cli_scheduler_and_workers_exclusive(tmp_path, capsys):
    code, err, written = _cli(tmp_path, capsys, SWEEP, "--scheduler", "tcp://127.0.0.1:1")
    assert code == 2 and "--workers" in err and written == []


def _row(i: int, s) -> dict:
    return {"point": i, "seed": s.point_seed(i), **s.point(i), "status": "ok", "reason": "", "generated": True,
            "fell": i % 2 == 0, "fall_time_s": 1.5 if i % 2 == 0 else None, "push_forward_n": 5.0}  # fmt: skip


def test_journal_keeps_whole_rows_and_drops_a_torn_line(tmp_path):
    s = load_sweep(write(tmp_path))
    cols = columns(s.names, ("forward",))
    out = tmp_path / "res.parquet"
    w = ResultsWriter(out, cols, [], {"digest": s.digest})
    for i in (2, 0, 1):
        w.append(_row(i, s))
    with open(csv_path(out), "a") as f:  # a crash while the next line was being written
        f.write("3,123,0.02,0.")
    rows = read_rows(out, cols)
    assert [r["point"] for r in rows] == [2, 0, 1]
    assert rows[0]["fell"] is True and rows[2]["fall_time_s"] is None and rows[0]["fall_time_s"] == 1.5
    assert rows[0]["walk.length"] == s.point(2)["walk.length"]
    assert check_output(s, out, resume=True) == rows  # the rows match this sweep's points
    w2 = ResultsWriter(out, cols, rows, {"digest": s.digest})  # resumed: the torn line is gone
    w2.close()
    import pyarrow.parquet as pq

    table = pq.read_table(out).to_pylist()
    assert [r["point"] for r in table] == [0, 1, 2]
    assert [r["point"] for r in read_rows(out, cols)] == [0, 1, 2]


def test_resume_refuses_another_sweeps_output(tmp_path):
    s = load_sweep(write(tmp_path))
    out = tmp_path / "res.parquet"
    ResultsWriter(out, columns(s.names, ("forward",)), [], {"digest": "0123"}).close()
    with pytest.raises(Exception, match="another sweep"):
        check_output(s, out, resume=True)


def test_restated_ranges_match_their_owners():
    from poppy_ctrl.cli import simulate as cli_sim
    from poppy_ctrl.scenarios import sweep as S
    from poppy_ctrl.sim import robustness
    from poppy_ctrl.walking.stabilizer import DCM_GAIN_MAX

    assert S.SIMULATE["p_gain"] == (32.0, 1.0, cli_sim.REGISTER_MAX)  # 32: the firmware default
    assert S.SIMULATE["dcm_gain"] == (cli_sim.DEFAULT_DCM_GAIN, 0.0, DCM_GAIN_MAX)
    assert S.SIMULATE["timestep"] == (cli_sim.DEFAULT_TIMESTEP, *cli_sim.TIMESTEP_RANGE)
    assert S.SIMULATE["hold"][2] == cli_sim.MAX_HOLD
    assert S.DIRECTIONS == robustness.DIRECTIONS
    assert S.STATES == cli_sim.STATES and S.SERVO_MODELS == cli_sim.SERVO_MODELS


@pytest.mark.parametrize("force", ["[10.0, 5.0]", "[]", "[5.0, 2000.0]", "'5'"])
def test_push_forces_must_be_an_increasing_list_in_range(tmp_path, force):
    text = SWEEP.replace('directions = ["forward"]', f'directions = ["forward"]\nforce = {force}')
    with pytest.raises(TaskFileError, match=r"pushes\.force"):
        load_sweep(write(tmp_path, text))


def test_push_force_ladder(tmp_path):
    text = SWEEP.replace('directions = ["forward"]', 'directions = ["forward"]\nforce = [5, 10.0]')
    assert load_sweep(write(tmp_path, text)).pushes["forces"] == (5.0, 10.0)
    assert load_sweep(write(tmp_path)).pushes["forces"] == (5.0,)


COMMAND_SWEEP = """
kind = "sweep"
schema = 1
name = "command"
[command]
model = "real"
vx = 0.04
duration = 2.0
[[parameter]]
name = "command.vx"
values = [0.03, 0.06]
[[parameter]]
name = "timing.single"
values = [0.5]
"""


def test_a_velocity_command_base(tmp_path):
    s = load_sweep(write(tmp_path, COMMAND_SWEEP))
    assert s.command == {"vx": 0.04, "vy": 0.0, "yaw_rate_deg": 0.0, "duration": 2.0, "model": "real"}
    assert s.size == 2 and s.base == {} and s.point(1) == {"command.vx": 0.06, "timing.single": 0.5}


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (("[command]", 'base = "walk.toml"\n[command]'), "exactly one"),  # both a walk file and a command
        (("values = [0.03, 0.06]", "values = [0.03, 0.9]"), r"command\.vx"),  # outside the command's range
        (('name = "timing.single"', 'name = "walk.length"'), "walk file's key"),  # a walk-file key with a command
        (('model = "real"', 'model = "huge"'), r"command\.model"),
    ],
)
def test_bad_command_bases(tmp_path, edit, message):
    with pytest.raises(TaskFileError, match=message):
        load_sweep(write(tmp_path, COMMAND_SWEEP.replace(*edit, 1)))


def test_command_parameters_need_a_command_base(tmp_path):
    with pytest.raises(TaskFileError, match=r"needs a \[command\] base"):
        load_sweep(write(tmp_path, SWEEP.replace("walk.length", "command.vx")))
