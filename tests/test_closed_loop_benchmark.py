"""experiments/closed_loop_benchmark.py --smoke: stance, minimum P, verdicts, heat and speed tables."""

from __future__ import annotations

import csv
import importlib.util
import re
from pathlib import Path

import pytest

from poppy_ctrl.exceptions import InvalidInput
from poppy_ctrl.sim.benchmark import with_p_registers
from poppy_ctrl.walking.gains import recommended_gains


def _rows(path: Path) -> list[dict]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def _bench():
    path = Path(__file__).resolve().parents[1] / "experiments" / "closed_loop_benchmark.py"
    spec = importlib.util.spec_from_file_location("closed_loop_benchmark", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    return bench


def test_closed_loop_benchmark_smoke(tmp_path):
    bench = _bench()
    assert bench.main(["--out", str(tmp_path), "--smoke"]) == 0
    stance = _rows(tmp_path / "stance.csv")
    assert {r["gains"] for r in stance} == {"P 32", "P 32 / I 4", "P 32 / I 4 cancelled", "recommended"}
    minp = {r["loop"]: r for r in _rows(tmp_path / "min_p.csv")}
    assert set(minp) == {"open", "closed"} and minp["closed"]["min_p"] != "", minp
    lo, hi = bench.SMOKE_BRACKET
    assert lo <= int(minp["closed"]["min_p"]) <= hi
    verdicts = {r["gains"]: r for r in _rows(tmp_path / "verdicts.csv")}
    assert set(verdicts) == {"P 32 / I 4 / 70 %", "recommended"}
    assert verdicts["recommended"]["up"] == "1", verdicts  # walk_in_place_real stays up at the recommended gains
    heat = _rows(tmp_path / "heat.csv")
    assert heat and all(0 < float(r["rms_winding_over_stall"]) < 1 for r in heat)
    # the old figure samples the duty once per tick: a joint the walk never loads (the in-place walk's hip yaw)
    # can sit inside the gear play's dead band at every sample, so 0 is a valid figure there; the knees carry load
    assert all(0 <= float(r["rms_tick_duty_over_stall"]) < 1 for r in heat)
    assert all(float(r["rms_tick_duty_over_stall"]) > 0 for r in heat if "knee" in r["joint"])
    for r in _rows(tmp_path / "speed.csv"):
        assert float(r["loop_wall_s"]) > 0 and float(r["total_wall_s"]) >= float(r["loop_wall_s"])
    text = (tmp_path / "closed_loop_benchmark.md").read_text()
    for title in ("Stance stability", "Minimum P", "Verdict", "Heat", "Real-time factor", "Command:"):
        assert title in text, title


def test_p_registers_replace_one_joint_kind_on_both_sides():
    rec = recommended_gains("real")
    out = with_p_registers(rec, {"ankle_y": 128})
    assert out["l_ankle_y"].p == out["r_ankle_y"].p == 128
    assert all(out[j] == rec[j] for j in rec if not j.endswith("ankle_y")), "other joints keep their gains"
    assert with_p_registers(rec, {"abs_x": 64})["abs_x"].p == 64


@pytest.mark.parametrize(
    ("overrides", "needle"),
    [({"ankle": 96}, "joint kind 'ankle'"), ({"ankle_y": 255}, "[0, 254]"), ({"ankle_y": 96.0}, "integer"),
     ({"ankle_y": True}, "integer")],
)  # fmt: skip
def test_bad_p_registers_are_refused(overrides, needle):
    with pytest.raises(InvalidInput, match=re.escape(needle)):
        with_p_registers(recommended_gains("paper"), overrides)


@pytest.mark.parametrize("item", ["ankle_y=1.5", "knee=64", "ankle_y=300"])
def test_the_benchmark_refuses_a_bad_p_register_and_writes_nothing(tmp_path, item, capsys):
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as e:
        _bench().main(["--out", str(out), "--p-register", item])
    assert e.value.code == 2 and "--p-register" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.parametrize(
    ("args", "needle"),
    [(["--step-lateral", "6"], "--step-lateral"), (["--step-lateral", "nan"], "--step-lateral"),
     (["--fastest", "--step-lateral", "1"], "no --p-register, --step-lateral"),
     (["--integral-cancel", "yes"], "--integral-cancel"),
     (["--fastest", "--integral-cancel", "off"], "--integral-cancel or --soft-dcm-scale with it"),
     (["--soft-dcm-scale", "2"], "--soft-dcm-scale"),
     (["--fastest", "--soft-dcm-scale", "off"], "--soft-dcm-scale with it"),
     (["--friction-feedforward", "3"], "--friction-feedforward"), (["--friction-release", "1.5"], "--friction-release"),
     (["--friction-release", "nan"], "--friction-release"), (["--fastest", "--friction-release", "1"], "--fastest")],
)  # fmt: skip
def test_the_benchmark_refuses_a_bad_step_lateral_and_writes_nothing(tmp_path, args, needle, capsys):
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as e:
        _bench().main(["--out", str(out), *args])
    assert e.value.code == 2 and needle in capsys.readouterr().err
    assert not out.exists()
