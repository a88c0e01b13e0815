"""Ctrl-C inside CasADi: exit 130 at once, one line on stderr, nothing written.

CasADi swallows a KeyboardInterrupt raised inside its C++ (IPOPT reports a failed solve, fatrop runs on), and
``casadi.nlpsol`` runs for up to a second or more in C++ without returning to Python. The subprocess tests
mark the moment the command enters the C++ call (a line on stdout from a wrapper around the real call), send
SIGINT just after it, and time the exit. The in-process test checks the library side: an interrupted solve
raises KeyboardInterrupt instead of returning a failure the planner would answer with its next solver.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

MAX_LATENCY = 3.0  # [s] this test's bound from SIGINT to the process's end (measured median: ~0.4 s)
MAX_MESSAGE_LATENCY = 1.0  # [s] from SIGINT to the "interrupted" line (measured: <= 0.26 s; the N=20 build
# alone takes 0.9-1.6 s on the 2-core development machine, so waiting for it to return would exceed this)

DRIVER = r"""
import sys
import time
from poppy_ctrl.trajopt import transcription

where, argv = sys.argv[1], sys.argv[2:]
real_build, real_solve = transcription.SwingNLP._make_solver, transcription.SwingNLP.solve


def mark(text, nlp):
    sys.stdout.write(f"{text} N={nlp.N} {time.monotonic()!r}\n")
    sys.stdout.flush()


def build(self, solver, user):  # casadi.nlpsol: the Hessian and Jacobians derived in C++
    mark("enter build", self)
    f = real_build(self, solver, user)
    mark("left build", self)
    return f


def solve(self, *args, **kwargs):
    mark("enter solve", self)
    r = real_solve(self, *args, **kwargs)
    mark("left solve", self)
    return r


if where == "build":
    transcription.SwingNLP._make_solver = build
else:
    transcription.SwingNLP.solve = solve
from poppy_ctrl.cli import main

sys.exit(main(argv))
"""

# --clearance 0.15 cannot be met: the planner goes through fatrop and IPOPT at N = 12 and N = 20 (builds and
# solves of a second each), so every moment is inside CasADi; --pypot gives a second output to leave unwritten.
SWING = ["swing", "--out", "s.csv", "--pypot", "s.json", "--clearance", "0.15"]


@pytest.mark.parametrize(("where", "n"), [("build", 20), ("solve", 12)])
def test_ctrl_c_inside_casadi_exits_130_at_once_with_nothing_written(tmp_path, where, n):
    """SIGINT inside casadi.nlpsol building the N=20 NLP (the longest C++ call), or inside the first fatrop
    solve (which ignores it and, before, ended with exit 2: "infeasible", after trying every other solve)."""
    proc = subprocess.Popen(
        [sys.executable, "-c", DRIVER, where, *SWING],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    err_lines: list[tuple[float, str]] = []
    reader = threading.Thread(target=lambda: err_lines.extend((time.monotonic(), x) for x in proc.stderr))
    try:
        reader.start()
        for line in proc.stdout:  # until the command enters the C++ call for this N
            if line.startswith(f"enter {where} N={n} "):
                break
        else:
            pytest.fail(f"the command never entered the {where} of N={n}: {err_lines}")
        time.sleep(0.02)
        sent = time.monotonic()
        proc.send_signal(signal.SIGINT)
        proc.wait(timeout=60)
        latency = time.monotonic() - sent
        out = proc.stdout.read()
        reader.join(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    err = "".join(x for _, x in err_lines)
    assert proc.returncode == 130, f"exit {proc.returncode}: {err[-2000:]}"
    assert err == "poppy-ctrl: interrupted\n", f"stderr must be the one line: {err!r}"
    assert err_lines[0][0] - sent < MAX_MESSAGE_LATENCY, f"interrupted after {err_lines[0][0] - sent:.2f} s"
    assert latency < MAX_LATENCY, f"the process ended {latency:.2f} s after SIGINT"
    assert not [m for m in out.splitlines() if m.startswith("enter")], f"nothing more entered: {out}"
    assert list(tmp_path.iterdir()) == [], "nothing written, no temporary file left"


# The program as the entry point runs it, with a line on stdout just before main(): the moments are counted
# from there, not from the process's start (the interpreter's own start-up, before any of the program's code,
# took over 0.6 s on the loaded 2-core machine, and a SIGINT there ends it with "Fatal Python error").
AT_MAIN = r"""
import sys
from poppy_ctrl.cli import main

print("main", flush=True)
sys.exit(main(sys.argv[1:]))
"""


def test_ctrl_c_during_the_normal_python_path_still_exits_130(tmp_path):
    """SIGINT while the command runs Python code (endpoint IK, checks) is honoured as before."""
    p = subprocess.Popen(
        [sys.executable, "-c", AT_MAIN, *SWING], cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    assert p.stdout.readline() == b"main\n"
    time.sleep(1.0)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    assert p.returncode == 130 and err == b"poppy-ctrl: interrupted\n", (p.returncode, err)
    assert list(tmp_path.iterdir()) == []


IN_IMPORT = r"""
import enum, os, signal, sys
from poppy_ctrl import interrupt

if sys.argv[1] == "probe":  # the removal probe: the import check taken out
    interrupt._inside_import = lambda frame: False
real_create = enum.EnumType._create_
fired = False


def create(cls, *args, **kwargs):  # ProxSuite's native module init creates its enums through this
    global fired
    frame = sys._getframe(1)
    while frame is not None and not fired:
        if frame.f_code.co_filename.endswith(os.path.join("proxsuite", "__init__.py")):
            fired = True
            print("SIGINT inside the proxsuite import", flush=True)
            os.kill(os.getpid(), signal.SIGINT)
            for _ in range(10000):  # the Python handler runs here, inside the native init
                pass
        frame = frame.f_back
    return real_create(cls, *args, **kwargs)


enum.EnumType._create_ = create
from poppy_ctrl.cli import main

sys.exit(main(sys.argv[2:]))
"""


@pytest.mark.parametrize("probe", [False, True])
def test_ctrl_c_inside_a_native_import_exits_130(tmp_path, probe):
    """A KeyboardInterrupt raised while ProxSuite's native module initialises aborts the process (nanobind:
    "Critical nanobind error", SIGABRT). The CLI ends at once instead; the probe shows the abort is real."""
    p = subprocess.run(
        [sys.executable, "-c", IN_IMPORT, "probe" if probe else "fixed", *SWING],
        cwd=tmp_path,
        capture_output=True,
        timeout=120,
    )
    assert p.stdout == b"SIGINT inside the proxsuite import\n", "the premise: the signal came inside the import"
    if probe:
        assert p.returncode == -signal.SIGABRT and b"nanobind" in p.stderr, (p.returncode, p.stderr[-500:])
    else:
        assert (p.returncode, p.stderr) == (130, b"poppy-ctrl: interrupted\n")
        assert list(tmp_path.iterdir()) == []


def test_ctrl_c_at_any_moment_of_the_start_exits_130(tmp_path):
    """SIGINT at moments spread over the libraries' import and the first solves: always 130, one line,
    nothing written (before, one moment in ~15 ended by SIGINT or SIGABRT, or with a traceback)."""
    outcomes = []
    for i, delay in enumerate(np.linspace(0.05, 1.55, 6)):
        folder = tmp_path / str(i)
        folder.mkdir()
        p = subprocess.Popen(
            [sys.executable, "-c", AT_MAIN, *SWING], cwd=folder, stdout=subprocess.PIPE, stderr=subprocess.PIPE
        )
        assert p.stdout.readline() == b"main\n"
        time.sleep(delay)
        p.send_signal(signal.SIGINT)
        _, err = p.communicate(timeout=60)
        outcomes.append((round(float(delay), 2), p.returncode, err, sorted(x.name for x in folder.iterdir())))
    assert [o for o in outcomes if o[1:] != (130, b"poppy-ctrl: interrupted\n", [])] == [], outcomes


@pytest.mark.parametrize("solver", ["ipopt", "fatrop"])
def test_an_interrupted_solve_raises_instead_of_failing(solver):
    from poppy_ctrl.cli import get_argument_parser
    from poppy_ctrl.cli.swing import request_from_args
    from poppy_ctrl.trajopt.swing import Margins, SwingOptions, SwingPlanner

    request = request_from_args(get_argument_parser().parse_args(["swing", "--out", "x.csv", "--clearance", "0.15"]))
    planner = SwingPlanner(options=SwingOptions(solver=solver))
    nlp = planner.nlp("left", 0, solver, 20)
    request, q0, q1 = planner.endpoints(request)
    p = planner._parameters(nlp, request, q0, q1, Margins())
    w0 = planner.initial_guess(request, nlp, q0, q1)
    t0 = time.perf_counter()
    plain = nlp.solve(p, request.duration, w0)
    t_plain = time.perf_counter() - t0
    assert not plain.success, "the premise: an NLP that runs until its iteration limit"
    timer = threading.Timer(t_plain / 10, os.kill, (os.getpid(), signal.SIGINT))  # early in the same solve
    timer.start()
    try:
        with pytest.raises(KeyboardInterrupt):
            nlp.solve(p, request.duration, w0)
    finally:
        timer.cancel()
    # and the solver still works afterwards (the handler and stderr are restored)
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler
    again = nlp.solve(p, request.duration, w0)
    assert again.iterations == plain.iterations and np.allclose(again.w, plain.w)


NATIVE = r"""
import contextlib, ctypes, signal, sys
from poppy_ctrl import interrupt

prompt = sys.argv[1] == "prompt"
libc = ctypes.CDLL(None)
with interrupt.exit_promptly(130, "demo: interrupted") if prompt else contextlib.nullcontext():
    try:
        with interrupt.interruptible():
            # A native call that never looks at signals, for 3 s: SIGINT blocked in this thread (the
            # process's C-level handler still runs, in another thread), ctypes releasing the GIL like CasADi.
            signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
            print("in", flush=True)
            libc.sleep(3)
            signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
            print("returned", flush=True)
    except KeyboardInterrupt:
        print("KeyboardInterrupt", flush=True)
        sys.exit(7)
"""


@pytest.mark.parametrize("prompt", [True, False])
def test_a_native_call_deaf_to_sigint(prompt):
    """With exit_promptly the watchdog ends the process GRACE after SIGINT; without it (a library user, the
    demo) the call runs to its end and the interruption is raised then: it is never lost."""
    p = subprocess.Popen(
        [sys.executable, "-c", NATIVE, "prompt" if prompt else "library"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert p.stdout.readline() == "in\n"
    time.sleep(0.05)
    sent = time.monotonic()
    p.send_signal(signal.SIGINT)
    out, err = p.communicate(timeout=30)
    took = time.monotonic() - sent
    if prompt:
        assert (p.returncode, out, err) == (130, "", "demo: interrupted\n")
        assert took < MAX_MESSAGE_LATENCY, took
    else:
        assert (p.returncode, out, err) == (7, "KeyboardInterrupt\n", ""), "raised as soon as the call returned"
        assert took > 2.0, "the call ran to its end"


def _sigint_on_call(real, nth: int, only=lambda *args: True):
    """``real`` wrapped: its ``nth`` call (among those ``only`` accepts) raises SIGINT first. The Python handler
    runs inside ``signal.raise_signal`` itself, so the interruption lands inside this call, every time."""
    calls = 0

    def wrapper(*args, **kwargs):
        nonlocal calls
        if only(*args):
            calls += 1
            if calls == nth:
                signal.raise_signal(signal.SIGINT)
        return real(*args, **kwargs)

    return wrapper


def _watchdog_thread(thread, *args) -> bool:
    from poppy_ctrl.interrupt import _Watchdog

    return thread.name == _Watchdog.NAME


# Moments of interruptible()'s set-up and tear-down: (object, attribute, which call, whether the body runs)
SETUP_MOMENTS = {
    "watchdog Thread.start": (threading.Thread, "start", 1, False),
    "set_wakeup_fd (set-up)": (signal, "set_wakeup_fd", 1, False),
    "watchdog Thread.join": (threading.Thread, "join", 1, True),
    "set_wakeup_fd (tear-down)": (signal, "set_wakeup_fd", 2, True),
}


@pytest.mark.parametrize("moment", list(SETUP_MOMENTS))
def test_sigint_while_a_block_is_set_up_or_torn_down_restores_everything(monkeypatch, capsys, moment):
    """The race of issue 18: a SIGINT inside the watchdog's Thread.start() left sys.stderr silenced (the CLI's
    one-line message lost), the handler replaced and the wakeup fd set. Sent at each moment of the set-up and
    tear-down, it is raised once everything is restored."""
    from poppy_ctrl import interrupt

    owner, name, nth, body_runs = SETUP_MOMENTS[moment]
    stderr, handler = sys.stderr, signal.getsignal(signal.SIGINT)
    wakeup = signal.set_wakeup_fd(-1)
    signal.set_wakeup_fd(wakeup)
    ended = []
    monkeypatch.setattr(interrupt, "_end_process", lambda code, message: ended.append(code))  # never this process
    monkeypatch.setattr(interrupt, "GRACE", 60.0)  # the watchdog never acts here, however loaded the machine
    only = _watchdog_thread if owner is threading.Thread else (lambda *args: True)
    monkeypatch.setattr(owner, name, _sigint_on_call(getattr(owner, name), nth, only))
    ran = []
    try:
        with pytest.raises(KeyboardInterrupt), interrupt.exit_promptly(130, "test: interrupted"):
            with interrupt.interruptible():
                ran.append(True)
        restored = (sys.stderr is stderr, signal.getsignal(signal.SIGINT) is handler, signal.set_wakeup_fd(wakeup))
    finally:  # whatever happened, leave this process as it was for the next tests
        sys.stderr = stderr
        signal.signal(signal.SIGINT, handler)
        signal.set_wakeup_fd(wakeup)
    assert restored == (True, True, wakeup), "sys.stderr, the SIGINT handler and the wakeup fd restored"
    assert ran == ([True] if body_runs else []), "a SIGINT during the set-up stops the block before its body"
    assert (interrupt._depth, interrupt._prompt_exit, ended) == (0, None, [])
    assert not [t for t in threading.enumerate() if _watchdog_thread(t)], "the watchdog thread is stopped"
    print("heard", file=sys.stderr)
    assert capsys.readouterr().err == "heard\n", "stderr passes writes again"


SIGINT_IN_WATCHDOG_START = r"""
import os, signal, sys, threading
from poppy_ctrl.interrupt import _Watchdog

real_start = threading.Thread.start


def start(self):
    if self.name == _Watchdog.NAME:
        print("SIGINT inside the watchdog's start", flush=True)
        signal.raise_signal(signal.SIGINT)  # the Python handler runs inside this call
    return real_start(self)


threading.Thread.start = start
from poppy_ctrl.cli import main

sys.exit(main(sys.argv[1:]))
"""


def test_ctrl_c_inside_the_watchdogs_start_exits_130_with_the_message(tmp_path):
    """The CLI side of the race (before: exit 130 with an empty stderr, as in the CI failure)."""
    p = subprocess.run(
        [sys.executable, "-c", SIGINT_IN_WATCHDOG_START, *SWING], cwd=tmp_path, capture_output=True, timeout=120
    )
    assert p.stdout == b"SIGINT inside the watchdog's start\n", "the premise: the signal came inside the start"
    assert (p.returncode, p.stderr) == (130, b"poppy-ctrl: interrupted\n")
    assert list(tmp_path.iterdir()) == []
