"""A live Meshcat server on 127.0.0.1, driven with timeouts, torn down completely.

meshcat 0.3.2's ``Visualizer`` cannot be closed (``close()`` raises), blocks forever on a dead server and
binds the web port on every interface; this module therefore runs its own server process
(:mod:`poppy_ctrl.viewer._server`, loopback only, exits with its parent) and speaks Meshcat's ZeroMQ
protocol itself: every send and receive has a timeout, and :meth:`MeshcatServer.close` closes the socket
and terminates (then kills) the process. Use it as a context manager.
"""

from __future__ import annotations

import contextlib
import os
import selectors
import subprocess
import sys
import time

import zmq

from poppy_ctrl.exceptions import PoppyCtrlError
from poppy_ctrl.viewer.commands import pack, scene_commands
from poppy_ctrl.viewer.scene import Scene

START_TIMEOUT = 20.0  # [s] for the server to print its URLs
COMMAND_TIMEOUT = 10.0  # [s] per command round trip
STOP_TIMEOUT = 5.0  # [s] after SIGTERM before SIGKILL


class ViewerServerError(PoppyCtrlError):
    """The Meshcat server could not be started, did not answer in time, or died."""


class MeshcatServer:
    """A Meshcat server process (web on ``host``, default 127.0.0.1; ZeroMQ on 127.0.0.1) and a ZeroMQ client to it
    (``web_url``, ``send``, ``close``)."""

    def __init__(self, port: int | None = None, start_timeout: float = START_TIMEOUT, host: str | None = None):
        self.proc: subprocess.Popen | None = None
        self.socket = None
        self._ctx = None
        args = [sys.executable, "-u", "-m", "poppy_ctrl.viewer._server", "--parent", str(os.getpid())]
        if port is not None:
            args += ["--port", str(int(port))]
        if host is not None:
            args += ["--host", str(host)]
        try:
            self.proc = subprocess.Popen(
                args, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True
            )
            urls = self._read_urls(start_timeout)
            self.zmq_url, self.web_url = urls["zmq_url"], urls["web_url"]
            self._ctx = zmq.Context()
            self.socket = self._ctx.socket(zmq.REQ)
            ms = int(1000 * COMMAND_TIMEOUT)
            for opt, val in ((zmq.RCVTIMEO, ms), (zmq.SNDTIMEO, ms), (zmq.LINGER, 0)):
                self.socket.setsockopt(opt, val)
            self.socket.connect(self.zmq_url)
        except BaseException:
            self.close()
            raise

    def _read_urls(self, timeout: float) -> dict[str, str]:
        urls: dict[str, str] = {}
        deadline = time.monotonic() + timeout
        sel = selectors.DefaultSelector()
        sel.register(self.proc.stdout, selectors.EVENT_READ)
        buf = b""
        try:
            while len(urls) < 2:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise ViewerServerError(f"the Meshcat server did not start within {timeout:g} s")
                if not sel.select(left):
                    continue
                chunk = os.read(self.proc.stdout.fileno(), 4096)
                if not chunk:
                    err = self.proc.stderr.read().decode(errors="replace").strip().splitlines()
                    last = err[-1] if err else f"exit code {self.proc.wait()}"
                    raise ViewerServerError(f"the Meshcat server exited at start: {last}")
                buf += chunk
                *lines, buf = buf.split(b"\n")
                for line in lines:
                    key, _, value = line.decode(errors="replace").strip().partition("=")
                    if key in ("zmq_url", "web_url"):
                        urls[key] = value
        finally:
            sel.close()
        return urls

    @property
    def pid(self) -> int | None:
        return None if self.proc is None else self.proc.pid

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def request(self, frames: list[bytes]) -> bytes:
        """One ZeroMQ round trip; :class:`ViewerServerError` on a timeout or a dead server."""
        if not self.alive() or self.socket is None:
            raise ViewerServerError("the Meshcat server is not running")
        try:
            self.socket.send_multipart(frames)
            return self.socket.recv()
        except zmq.Again:
            raise ViewerServerError(f"the Meshcat server did not answer within {COMMAND_TIMEOUT:g} s") from None

    def send(self, command: dict) -> None:
        reply = self.request([command["type"].encode(), command["path"].encode(), pack(command)])
        if reply != b"ok":
            raise ViewerServerError(f"the Meshcat server refused a {command['type']} command: {reply[:200]!r}")

    def show(self, scene: Scene, speed: float = 1.0) -> None:
        """Draw ``scene`` (replacing what was drawn before); it animates in every connected browser."""
        self.send({"type": "delete", "path": "/poppy"})
        for cmd in scene_commands(scene, speed):
            self.send(cmd)

    def close(self) -> None:
        """Close the client and stop the server process (SIGTERM, then SIGKILL); safe to call twice."""
        if self.socket is not None:
            with contextlib.suppress(zmq.ZMQError):
                self.socket.close(linger=0)
            self.socket = None
        if self._ctx is not None:
            with contextlib.suppress(zmq.ZMQError):
                self._ctx.term()
            self._ctx = None
        if self.proc is not None:
            if self.proc.poll() is None:
                self.proc.terminate()
                try:
                    self.proc.wait(STOP_TIMEOUT)
                except subprocess.TimeoutExpired:
                    self.proc.kill()
                    self.proc.wait(STOP_TIMEOUT)
            for stream in (self.proc.stdout, self.proc.stderr):
                if stream is not None:
                    stream.close()
            self.proc = None

    def __enter__(self) -> MeshcatServer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):  # last resort; close() is the API
        with contextlib.suppress(Exception):
            self.close()
