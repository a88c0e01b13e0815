"""The Meshcat server process (run by ``meshcat_backend``): ``python -m poppy_ctrl.viewer._server``.

Meshcat's own server listens on every interface and cannot be given a web port; this one binds the ZeroMQ
socket to 127.0.0.1 only and the web socket to ``--host`` (default 127.0.0.1: to be watched from another
machine, the user names an interface, e.g. 0.0.0.0), takes ``--port`` and exits when its parent process is gone
(so a killed parent leaves nothing behind). Prints ``zmq_url=...`` and ``web_url=...`` on stdout when ready; a
web port in use is one line on stderr naming it (exit 1).
"""

from __future__ import annotations

import argparse
import errno
import os
import socket
import sys

import tornado.ioloop
import tornado.web
from meshcat.servers.zmqserver import (
    VIEWER_HTML,
    VIEWER_ROOT,
    StaticFileHandlerNoCache,
    WebSocketHandler,
    ZMQWebSocketBridge,
)

HOST = "127.0.0.1"
PARENT_CHECK_MS = 500  # [ms] how often the server checks that its parent is alive


class _LoopbackApp(tornado.web.Application):
    web_host = HOST  # the web socket's interface (set from --host); ZeroMQ stays on loopback

    def listen(self, port, address=HOST, **kwargs):  # every listen() of the bridge binds to web_host only
        return super().listen(port, address=self.web_host, **kwargs)


class LoopbackBridge(ZMQWebSocketBridge):
    def make_app(self):
        return _LoopbackApp(
            [
                (r"/static/(.*)", StaticFileHandlerNoCache, {"path": VIEWER_ROOT, "default_filename": VIEWER_HTML}),
                (r"/", WebSocketHandler, {"bridge": self}),
            ]
        )


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--port", type=int, default=None, help="web port (default: the first free from 7000)")
    p.add_argument("--host", default=HOST, help="interface the web server listens on (default 127.0.0.1)")
    p.add_argument("--parent", type=int, default=None, help="exit when this process id is no longer the parent")
    args = p.parse_args(argv)
    _LoopbackApp.web_host = args.host
    try:
        bridge = LoopbackBridge(host=HOST, port=args.port)
    except OSError as e:
        if e.errno == errno.EADDRINUSE:
            print(f"web port {args.port} on {args.host} is in use; give another --port", file=sys.stderr, flush=True)
        else:
            print(f"cannot listen on {args.host} port {args.port}: {e.strerror or e}", file=sys.stderr, flush=True)
        return 1
    web_url = bridge.web_url
    if args.host != HOST:
        shown = socket.gethostname() if args.host in ("0.0.0.0", "::", "") else args.host
        web_url = web_url.replace(f"//{HOST}:", f"//{shown}:", 1)
    print(f"zmq_url={bridge.zmq_url}", flush=True)
    print(f"web_url={web_url}", flush=True)
    if args.parent is not None:

        def check():
            if os.getppid() != args.parent:
                os._exit(0)

        tornado.ioloop.PeriodicCallback(check, PARENT_CHECK_MS).start()
    try:
        bridge.run()
    except KeyboardInterrupt:
        pass
    return 0


if __name__ == "__main__":
    sys.exit(main())
