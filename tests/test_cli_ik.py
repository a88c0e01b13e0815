"""``poppy-ctrl ik``: the batch contract (columns, validation, atomic output, exit codes)."""

from __future__ import annotations

import csv
import subprocess
import sys
from pathlib import Path
from typing import ClassVar

import numpy as np
import pytest

from poppy_ctrl.cli import main
from poppy_ctrl.cli.ik import DEFAULT_SOLVER
from poppy_ctrl.exceptions import InvalidInput, UnknownName
from poppy_ctrl.ik import SOLVERS
from poppy_ctrl.ik.jacobian import JacobianSolver
from poppy_ctrl.kinematics.frames import paper_to_pelvis

JOINTS = ["l_hip_x", "l_hip_z", "l_hip_y", "l_knee_y", "l_ankle_y"]
HEADER = ["x", "y", "z", *JOINTS, "converged", "error_m", "iterations", "time_s"]


def run_cli(argv, capsys):
    """In-process CLI call -> (exit code, stdout, stderr); argparse errors exit through SystemExit."""
    try:
        rc = main(argv)
    except SystemExit as e:
        rc = e.code
    out, err = capsys.readouterr()
    return rc, out, err


def write_targets(path: Path, points, header="x,y,z") -> Path:
    lines = [header] + [",".join(repr(float(v)) for v in p) for p in points]
    path.write_text("\n".join(lines) + "\n")
    return path


def read_rows(path: Path) -> tuple[list[str], list[dict[str, float]]]:
    with path.open(newline="") as f:
        r = csv.DictReader(line for line in f if not line.startswith("#"))
        return list(r.fieldnames), [{k: float(v) for k, v in row.items()} for row in r]


@pytest.fixture
def fk_targets(left_leg, tmp_path):
    rng = np.random.default_rng(5)
    qs = left_leg.random_q(rng, 12)
    pts = np.array([left_leg.fk(q) for q in qs])
    far = left_leg.fk(left_leg.neutral()) + np.array([1.0, 0.0, 0.0])  # unreachable row
    return write_targets(tmp_path / "targets.csv", [*pts, far]), np.vstack([pts, far])


def test_default_solver_is_registered():
    assert DEFAULT_SOLVER in SOLVERS, "the default --solver must be a registry name"


@pytest.mark.parametrize("solver", ["ccd", "jacobian"])
def test_happy_path_columns_and_consistency(left_leg, fk_targets, tmp_path, capsys, solver):
    inp, pts = fk_targets
    out = tmp_path / "out.csv"
    max_iter = 400 if solver == "ccd" else 2000  # the paper-setting Jacobian needs ~600 small steps
    argv = ["ik", "--targets", str(inp), "--out", str(out), "--solver", solver, "--max-iter", str(max_iter)]
    argv.append("--summary")
    if solver == "jacobian":
        argv += ["--q0", "0,0,0,0.0175,0"]  # off the straight-knee singularity
    rc, stdout, err = run_cli(argv, capsys)
    assert rc == 0 and err == "", f"happy path must succeed silently on stderr: {err}"
    header, rows = read_rows(out)
    assert header == HEADER, "columns: x,y,z, one per joint (by name), converged, error_m, iterations, time_s"
    assert len(rows) == len(pts), "one row per target"
    for row, p in zip(rows, pts):
        q = np.array([row[j] for j in JOINTS])
        np.testing.assert_allclose([row["x"], row["y"], row["z"]], p, err_msg="targets are echoed")
        assert left_leg.within_limits(q, 1e-9), "written configurations stay in the limits"
        err_m = np.linalg.norm(left_leg.fk(q) - p)
        assert abs(err_m - row["error_m"]) < 1e-9, "error_m is the distance of fk(q) to the target"
        assert row["converged"] == float(err_m <= 0.01), "converged = 1 iff within the default 1 cm"
        assert 0 <= row["iterations"] <= max_iter and row["time_s"] >= 0
    assert rows[-1]["converged"] == 0, "the 1 m-away target is reported as not converged"
    n_conv = sum(int(r["converged"]) for r in rows)
    # The paper's baselines reach 1 cm on 76-92 % of FK targets (experiments/ik_benchmark.py): 12 reachable here.
    assert n_conv >= 0.7 * (len(rows) - 1), f"{solver}: most FK targets should converge, got {n_conv}/{len(rows)}"
    assert f"{len(rows)} targets, {n_conv} converged" in stdout and "median time" in stdout


def test_tol_and_max_iter_pass_through(fk_targets, tmp_path, capsys):
    inp, _ = fk_targets
    out = tmp_path / "o.csv"
    rc, _, _ = run_cli(["ik", "--targets", str(inp), "--out", str(out), "--max-iter", "3", "--tol", "1e-6"], capsys)
    assert rc == 0
    _, rows = read_rows(out)
    assert all(r["iterations"] <= 3 for r in rows), "--max-iter caps the iterations"
    assert all(r["converged"] == float(r["error_m"] <= 1e-6) for r in rows), "--tol sets the convergence test"


def test_q0_changes_the_start(tmp_path, capsys):
    """The paper-setting Jacobian reaches the paper's T2 from a flexed knee, not from the singular zero pose."""
    inp = write_targets(tmp_path / "t2.csv", [paper_to_pelvis((13.0, -11.0, -25.0))])
    res = {}
    for name, extra in (("zero", []), ("knee1", ["--q0", "0,0,0,0.0175,0"])):
        out = tmp_path / f"{name}.csv"
        args = ["ik", "--targets", str(inp), "--out", str(out), "--solver", "jacobian", "--max-iter", "2000", *extra]
        rc, _, _ = run_cli(args, capsys)
        assert rc == 0
        res[name] = read_rows(out)[1][0]
    assert res["knee1"]["converged"] == 1 and res["zero"]["converged"] == 0, res


def test_q0_nearest_starts_each_target_from_the_nearest_table_pose(left_leg, tmp_path, capsys):
    """--q0 nearest: the rows are solve_batch(targets, "nearest")'s, every target converged in fewer
    iterations than from the zero pose."""
    from poppy_ctrl.ik.qp import QPSolver

    qs = left_leg.random_q(np.random.default_rng(47), 40)
    src = write_targets(tmp_path / "t.csv", [left_leg.fk(q) for q in qs])
    iterations = {}
    for name, extra in (("zero", []), ("nearest", ["--q0", "nearest"])):
        out = tmp_path / f"{name}.csv"
        rc, _, err = run_cli(["ik", "--targets", str(src), "--out", str(out), *extra], capsys)
        assert rc == 0, err
        _, rows = read_rows(out)
        assert all(r["converged"] == 1 for r in rows)
        iterations[name] = sum(r["iterations"] for r in rows)
    expected = QPSolver(left_leg).solve_batch(np.array([[r["x"], r["y"], r["z"]] for r in rows]), "nearest")
    got = np.array([[r[j] for j in JOINTS] for r in rows])
    assert np.allclose(got, expected.q, atol=1e-12)
    assert iterations["nearest"] < iterations["zero"], iterations


def test_other_chain_and_urdf(tmp_path, capsys, robot):
    urdf = Path(__file__).resolve().parents[1] / "urdf" / "poppy_legs.urdf"
    chain = robot.chain("pelvis", "r_sole")
    p = chain.fk(np.radians([-5.0, -5.0, -20.0, 40.0, -20.0]))
    inp = write_targets(tmp_path / "r.csv", [p])
    out = tmp_path / "r_out.csv"
    argv = ["ik", "--targets", str(inp), "--out", str(out), "--urdf", str(urdf), "--tip", "r_sole", "--solver", "ccd"]
    rc, _, err = run_cli(argv, capsys)
    assert rc == 0, err
    header, rows = read_rows(out)
    assert header[3:8] == chain.joint_names and rows[0]["converged"] == 1


class FakeBackendSolver(JacobianSolver):
    """A solver with a ``backend`` parameter, to check that --backend reaches the constructor."""

    name = "fake_backend"
    seen: ClassVar[list[str]] = []

    def __init__(self, chain, *, backend: str = "a", **kw):
        if backend not in ("a", "b"):
            raise UnknownName("backend", backend, ("a", "b"))
        FakeBackendSolver.seen.append(backend)
        super().__init__(chain, gamma=1.0, **kw)


def test_backend_passed_only_to_solvers_with_backends(monkeypatch, fk_targets, tmp_path, capsys):
    monkeypatch.setitem(SOLVERS, "fake_backend", f"{__name__}:FakeBackendSolver")
    inp, _ = fk_targets
    out = tmp_path / "b.csv"
    base = ["ik", "--targets", str(inp), "--out", str(out), "--max-iter", "50"]
    rc, _, err = run_cli([*base, "--solver", "fake_backend", "--backend", "b"], capsys)
    assert rc == 0 and FakeBackendSolver.seen[-1] == "b" and out.exists(), err
    out.unlink()
    rc, _, err = run_cli([*base, "--solver", "fake_backend", "--backend", "zz"], capsys)
    assert rc == 2 and '"zz"' in err and not out.exists()


def _bad_cases(tmp_path: Path, good: Path):
    nan = tmp_path / "nan.csv"
    nan.write_text("x,y,z\n0.1,nan,-0.3\n")
    text = tmp_path / "text.csv"
    text.write_text("x,y,z\n0.1,abc,-0.3\n")
    hdr = write_targets(tmp_path / "hdr.csv", [[0.1, 0.0, -0.3]], header="a,b,c")
    empty = tmp_path / "empty.csv"
    empty.write_text("")
    g = str(good)
    return [
        (["--targets", str(tmp_path / "missing.csv")], "missing.csv"),
        (["--targets", str(hdr)], "a,b,c"),
        (["--targets", str(nan)], "nan"),
        (["--targets", str(text)], "abc"),
        (["--targets", str(empty)], "empty"),
        (["--targets", g, "--tip", "l_nose"], "l_nose"),
        (["--targets", g, "--base", "torso"], "torso"),
        (["--targets", g, "--solver", "magic"], "magic"),
        (["--targets", g, "--tol", "0"], "tol"),
        (["--targets", g, "--tol", "-1"], "-1"),
        (["--targets", g, "--tol", "nan"], "nan"),
        (["--targets", g, "--tol", "abc"], "abc"),
        (["--targets", g, "--max-iter", "0"], "--max-iter"),
        (["--targets", g, "--max-iter", "2.5"], "2.5"),
        (["--targets", g, "--q0", "0,0,0"], "0,0,0"),
        (["--targets", g, "--q0", "0,0,0,3,0"], "0,0,0,3,0"),
        (["--targets", g, "--q0", "0,0,x,0,0"], "0,0,x,0,0"),
        (["--targets", g, "--backend", "proxqp"], "--backend"),
        (["--targets", g, "--urdf", str(tmp_path / "none.urdf")], "none.urdf"),
    ]


def test_bad_inputs_exit_2_one_line_no_output(tmp_path, capsys):
    good = write_targets(tmp_path / "good.csv", [[0.05, 0.07, -0.3]])
    for args, named in _bad_cases(tmp_path, good):
        out = tmp_path / "out.csv"
        rc, stdout, err = run_cli(["ik", "--out", str(out), "--solver", "ccd", *args], capsys)
        lines = err.strip().splitlines()
        assert rc == 2, f"{args}: exit code {rc}, expected 2"
        assert len(lines) == 1, f"{args}: stderr must be one line, got {err!r}"
        assert named in lines[0], f"{args}: the message must name {named!r}: {lines[0]}"
        assert "Traceback" not in err and stdout == ""
        assert not out.exists(), f"{args}: no output file on error"
        assert not list(tmp_path.glob(".out.csv.*")), "no temporary file left behind"


def test_bad_out_paths(tmp_path, capsys):
    good = write_targets(tmp_path / "good.csv", [[0.05, 0.07, -0.3]])
    for out, named in ((tmp_path / "nodir" / "o.csv", "nodir"), (tmp_path, str(tmp_path)), (good, "good.csv")):
        before = good.read_text()
        rc, _, err = run_cli(["ik", "--targets", str(good), "--out", str(out)], capsys)
        assert rc == 2 and named in err and len(err.strip().splitlines()) == 1, err
        assert good.read_text() == before, "the input is never overwritten"


def test_failure_mid_batch_leaves_no_file_and_keeps_old_one(monkeypatch, fk_targets, tmp_path, capsys):
    inp, _ = fk_targets
    out = tmp_path / "out.csv"
    out.write_text("previous results\n")
    calls = {"n": 0}
    real = JacobianSolver.solve

    def flaky(self, target, q0=None):
        calls["n"] += 1
        if calls["n"] == 3:
            raise InvalidInput("simulated failure on the third target")
        return real(self, target, q0)

    monkeypatch.setattr(JacobianSolver, "solve", flaky)
    args = ["ik", "--targets", str(inp), "--out", str(out), "--solver", "jacobian", "--max-iter", "20"]
    rc, _, err = run_cli(args, capsys)
    assert rc == 2 and "third target" in err
    assert out.read_text() == "previous results\n", "a failed run must not touch an existing output"


def test_installed_console_script(fk_targets, tmp_path):
    """One real process through the installed entry point (``.venv/bin/poppy-ctrl``)."""
    exe = Path(sys.executable).with_name("poppy-ctrl")
    assert exe.is_file(), f"console script not installed next to {sys.executable}"
    inp, pts = fk_targets
    out = tmp_path / "sub.csv"
    argv = [str(exe), "ik", "--targets", str(inp), "--out", str(out), "--solver", "ccd", "--max-iter", "300"]
    proc = subprocess.run([*argv, "--summary"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert f"{len(pts)} targets" in proc.stdout
    header, rows = read_rows(out)
    assert header == HEADER and len(rows) == len(pts)
    bad = subprocess.run([*argv[:-4], "--solver", "nope"], capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "nope" in bad.stderr and "Traceback" not in bad.stderr


def test_targets_are_solved_by_solve_batch(left_leg, tmp_path, capsys, monkeypatch):
    """The rows are the solver's batch results (one solve_batch call for the whole file)."""
    from poppy_ctrl.ik.qp import QPSolver

    qs = left_leg.random_q(np.random.default_rng(31), 25)
    src = write_targets(tmp_path / "t.csv", [left_leg.fk(q) for q in qs])
    calls = []
    real = QPSolver.solve_batch

    def counted(self, targets, q0=None, **kw):
        calls.append(len(targets))
        return real(self, targets, q0, **kw)

    monkeypatch.setattr(QPSolver, "solve_batch", counted)
    out = tmp_path / "o.csv"
    rc, _, err = run_cli(["ik", "--targets", str(src), "--out", str(out)], capsys)
    assert rc == 0, err
    assert calls == [25]
    _, rows = read_rows(out)
    expected = real(QPSolver(left_leg), np.array([[r["x"], r["y"], r["z"]] for r in rows]))
    got = np.array([[r[j] for j in JOINTS] for r in rows])
    assert np.allclose(got, expected.q, atol=1e-12) and all(r["converged"] == 1 for r in rows)


def test_the_solver_registry_imports_no_numerical_library():
    """The CLI reads SOLVERS to build --solver's choices: that must not load numpy, Pinocchio or CasADi."""
    code = (
        "import sys; from poppy_ctrl.ik import SOLVERS; assert SOLVERS; "
        "print(sorted(m for m in ('numpy', 'pinocchio', 'casadi') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]", out
