"""What the parallel test run (pytest-xdist workers) and concurrent commands share is safe to share.

The CasADi code-generation cache (poppy_ctrl/codegen.py, ``$POPPY_CTRL_CACHE``) is one folder for every process:
processes that build the same library at the same moment each end with a whole, loadable file.
"""

from __future__ import annotations

import math
import os
import shutil
import subprocess
import sys
import time

import pytest

VALUE_TOL = 1e-14  # the compiled function against the formula
PROCESSES = 3
START_DELAY = 4.0  # [s] after launch, when every process builds (after its imports, even on a loaded machine)

BUILD_AT = r"""
import sys, time
import casadi as ca
import numpy as np
from poppy_ctrl import codegen


def build():
    x = ca.SX.sym("x", 3)
    return ca.Function("poppy_test_race", [x], [ca.sin(x) * ca.sumsqr(x)])


start, key = float(sys.argv[1]), sys.argv[2]
while time.time() < start:
    time.sleep(0.001)
f = codegen.compiled("poppy_test_race", key, build)
print(codegen.last_outcome("poppy_test_race"))
print(repr(float(f(np.ones(3))[0])))
"""


@pytest.mark.skipif(shutil.which(os.environ.get("CC") or "cc") is None, reason="no C compiler")
def test_processes_building_one_library_at_once_each_load_a_whole_file(tmp_path):
    env = {**os.environ, "POPPY_CTRL_CACHE": str(tmp_path), "POPPY_CTRL_CODEGEN": "1"}
    start = time.time() + START_DELAY
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", BUILD_AT, repr(start), f"race {tmp_path}"],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        for _ in range(PROCESSES)
    ]
    results = [(*p.communicate(timeout=300), p.returncode) for p in procs]
    libraries = list(tmp_path.glob("poppy_test_race_*.so"))
    assert len(libraries) == 1, f"one library under one hash: {libraries}"
    for out, err, code in results:
        assert code == 0, err[-2000:]
        outcome, value = out.splitlines()
        assert outcome == f"compiled: {libraries[0]}", outcome  # not the virtual machine after a failed load
        assert abs(float(value) - 3 * math.sin(1.0)) < VALUE_TOL
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".")], "no staged file left behind"
