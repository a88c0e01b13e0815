"""Shared fixtures. Randomness is seeded: hypothesis runs derandomized, numpy uses fixed seeds."""

from __future__ import annotations

import signal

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


@pytest.fixture
def no_leaks():
    """Fails a test that leaves a child process alive or a listening port open (the viewer's servers).

    Yields a list: append the ports the test used; each must refuse connections afterwards.
    """
    import socket
    import time

    import psutil

    me = psutil.Process()
    before = {p.pid for p in me.children(recursive=True)}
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
            assert s.connect_ex(("127.0.0.1", port)) != 0, f"port {port} still accepts connections after the test"
