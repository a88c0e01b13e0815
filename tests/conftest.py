"""Shared fixtures. Randomness is seeded: hypothesis runs derandomized, numpy uses fixed seeds."""

from __future__ import annotations

import os
import signal
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import HealthCheck, settings

from poppy_ctrl.kinematics.robot import RobotModel

settings.register_profile(
    "poppy",
    derandomize=True,
    database=None,
    deadline=None,
    max_examples=50,
    suppress_health_check=[HealthCheck.too_slow],
)
settings.load_profile("poppy")

# A test run started in the background by a non-interactive shell inherits SIGINT ignored, and so would every
# command a test starts: the Ctrl-C tests would then wait for an exit that never comes. Children of a process
# with a handler start with the default disposition.
if signal.getsignal(signal.SIGINT) == signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)


@pytest.hookimpl(tryfirst=True)
def pytest_xdist_auto_num_workers(config):
    """``-n auto`` (``make test``): one worker per core plus one. About 40 % of the suite's worker time is spent
    waiting, not computing (real-time playback on pypot's dummy robot, Ctrl-C moments, notebook kernels, browsers,
    child processes): the extra worker computes meanwhile. Measured on the shared 2-core machine (docs/development.md):
    3 workers 31 % faster than 2 on the waiting-heavy files, 4 slower than 3. ``PYTEST_XDIST_AUTO_NUM_WORKERS`` or an
    explicit ``-n N`` still decide."""
    if config.option.numprocesses != "auto" or os.environ.get("PYTEST_XDIST_AUTO_NUM_WORKERS"):
        return None  # xdist's own rules
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return cores + 1


@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config, items):
    """Under pytest-xdist (``make test``: ``-n auto --dist loadgroup``) the tests of a module that use one of its
    module-scoped fixtures (a generated walk, a planner) run on one worker, so the fixture is computed once;
    every other test is scheduled on its own. A test may also name its group: ``@pytest.mark.xdist_group("x")``."""
    for item in items:
        info = getattr(item, "_fixtureinfo", None)
        if info is None or item.get_closest_marker("xdist_group") is not None:
            continue
        module = item.nodeid.split("::")[0]
        for name in info.names_closure:
            defs = info.name2fixturedefs.get(name) or ()
            if any(d.scope in ("module", "package", "class") and d.baseid.startswith(module) for d in defs):
                item.add_marker(pytest.mark.xdist_group(module))
                break


@pytest.fixture(scope="session")
def robot() -> RobotModel:
    """The project's generated lower-body model."""
    return RobotModel.default("legs")


@pytest.fixture
def left_leg(robot):
    """pelvis -> l_ankle chain (the paper's leg)."""
    return robot.chain("pelvis", "l_ankle")


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(20261213)


def _our_listeners(port: int, me, since: float) -> list:
    """The processes listening on 127.0.0.1:``port`` that this test may have left: this process, one of its
    descendants, or an orphan (reparented to init) started during the test. Another process on the port is
    not a leak: under pytest-xdist, or beside other test runs on the machine, a server started elsewhere may
    take a port the moment this test's server freed it (the viewer picks the first free port from 7000)."""
    import psutil

    ours = []
    for c in psutil.net_connections(kind="inet"):
        if c.status != psutil.CONN_LISTEN or c.laddr.port != port or c.pid is None:
            continue  # pid None: another user's process, never one this test started
        try:
            p = psutil.Process(c.pid)
            lineage = {a.pid for a in p.parents()}
            if p.pid == me.pid or me.pid in lineage or (p.ppid() == 1 and p.create_time() >= since):
                ours.append((p.pid, p.cmdline()))
        except psutil.NoSuchProcess:
            continue
    return ours


@pytest.fixture
def no_leaks():
    """Fails a test that leaves a child process alive or a listening port open (the viewer's servers).

    Yields a list: append the ports the test used; each must refuse connections afterwards, or be held by a
    process this test did not start (see :func:`_our_listeners`).
    """
    import socket
    import time

    import psutil

    me = psutil.Process()
    before = {p.pid for p in me.children(recursive=True)}
    since = time.time() - 1.0  # [s] process start times are rounded
    ports: list[int] = []
    yield ports
    deadline = time.monotonic() + 10.0  # [s] grace for processes that are exiting
    left = []
    while time.monotonic() < deadline:
        left = [p for p in me.children(recursive=True) if p.pid not in before and p.is_running()]
        left = [p for p in left if p.status() != psutil.STATUS_ZOMBIE]
        if not left:
            break
        time.sleep(0.1)
    for p in left:
        p.kill()
    assert not left, f"the test left child processes: {[(p.pid, p.cmdline()) for p in left]}"
    for port in ports:
        with socket.socket() as s:
            s.settimeout(1.0)
            if s.connect_ex(("127.0.0.1", port)) == 0:
                left = _our_listeners(port, me, since)
                assert not left, f"port {port} still accepts connections after the test: {left}"


@pytest.fixture
def cli(capfd, monkeypatch):
    """``poppy-ctrl`` in this process: ``cli(argv, cwd=None)`` -> :class:`subprocess.CompletedProcess` (returncode,
    stdout, stderr as the program would give them, file-descriptor writes of native libraries included).

    For option checks where a subprocess adds nothing but its ~0.4 s start-up; the contract of the real process
    (the entry point's exit code, signals) keeps its subprocess tests (tests/test_cli_contract.py).
    """
    from poppy_ctrl.cli import main

    def run(argv, cwd=None) -> subprocess.CompletedProcess:
        argv = [str(a) for a in argv]
        if cwd is not None:
            monkeypatch.chdir(cwd)
        capfd.readouterr()  # only this command's output
        try:
            code = main(argv)
        except SystemExit as e:  # argparse: --help (0) and argument errors (2, the message already printed)
            code = e.code
            if isinstance(code, str):  # sys.exit("message"): the interpreter prints it and exits 1
                print(code, file=sys.stderr)
                code = 1
            code = 0 if code is None else code
        out, err = capfd.readouterr()
        return subprocess.CompletedProcess(["poppy-ctrl", *argv], code, out, err)

    return run
