"""The shared test helpers of tests/conftest.py catch what they are meant to."""

from __future__ import annotations

import socket

import psutil
import pytest
from conftest import _our_listeners


def test_a_port_this_process_listens_on_is_a_leak():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        left = _our_listeners(port, psutil.Process(), since=0.0)
        assert [pid for pid, _ in left] == [psutil.Process().pid], left
    assert _our_listeners(port, psutil.Process(), since=0.0) == [], "closed: nothing listens"


def test_the_cli_fixture_gives_exit_code_and_stderr(cli, tmp_path):
    usage = cli(["--help"])
    assert (usage.returncode, usage.stderr) == (0, "") and usage.stdout.startswith("usage: poppy-ctrl")
    parse = cli(["fk", "--units", "grad"], cwd=tmp_path)  # argparse: SystemExit(2)
    assert parse.returncode == 2 and parse.stderr.count("\n") == 1 and "'grad'" in parse.stderr, parse
    bad = cli(["fk", "--q", "1,2"])  # InvalidInput from run(): main returns 2
    assert bad.returncode == 2 and bad.stderr == 'poppy-ctrl fk: error: --q "1,2" has 2 values; expected 5\n', bad
    ok = cli(["fk", "--q", "0,0,0,0,0"])
    assert ok.returncode == 0 and ok.stdout.startswith("l_ankle in pelvis [m]:") and ok.stderr == "", ok


@pytest.fixture(scope="module")
def shared():
    return object()


def test_a_test_using_a_module_fixture_is_grouped_by_its_module(request, shared):
    mark = request.node.get_closest_marker("xdist_group")
    assert mark is not None and mark.args == ("tests/test_conftest_helpers.py",), mark


def test_a_test_without_one_is_not_grouped(request, tmp_path):
    assert request.node.get_closest_marker("xdist_group") is None


@pytest.mark.parametrize(
    ("option", "env", "expected"), [("auto", None, "cores+1"), (3, None, None), ("auto", "2", None)]
)
def test_auto_workers_are_one_per_core_plus_one(monkeypatch, option, env, expected):
    import os
    from types import SimpleNamespace

    from conftest import pytest_xdist_auto_num_workers

    if env is None:
        monkeypatch.delenv("PYTEST_XDIST_AUTO_NUM_WORKERS", raising=False)
    else:
        monkeypatch.setenv("PYTEST_XDIST_AUTO_NUM_WORKERS", env)
    config = SimpleNamespace(option=SimpleNamespace(numprocesses=option))
    want = len(os.sched_getaffinity(0)) + 1 if expected == "cores+1" else None  # None: xdist's own rules decide
    assert pytest_xdist_auto_num_workers(config) == want
