"""``poppy-ctrl``: the command line. Each sub-command lives in its own module of this package.

A sub-command module defines ``add_parser(subparsers)`` (registering its arguments and setting
``func``) and a ``run(args) -> int``. Every :class:`~poppy_ctrl.exceptions.PoppyCtrlError` becomes
exit code 2 with a one-line message on stderr and no traceback.
"""

from __future__ import annotations

import argparse
import importlib
import re
import signal
import sys
import threading
import warnings
from contextlib import nullcontext

from poppy_ctrl import __version__, interrupt
from poppy_ctrl.exceptions import PoppyCtrlError

PROG = "poppy-ctrl"
INTERRUPTED = f"{PROG}: interrupted"
# Sub-command modules, in the order --help lists them.
COMMANDS = ("fk", "ik", "demo", "swing", "walk", "view", "simulate", "sweep")


class OneLineParser(argparse.ArgumentParser):
    """argparse with a one-line error message (exit 2) instead of usage + message.

    Values that start with a minus and a digit (``--q -0.1,0,0.5,0,0``), ``-inf`` or ``-nan`` are read as
    values, not options (so the range check can name them): argparse would only do so for a single negative
    number. No option of ours starts with ``-<digit>``, ``-i`` or ``-n``.
    """

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = re.compile(r"^-(\.?\d|inf|nan)", re.IGNORECASE)

    def error(self, message: str):
        self.exit(2, f"{self.prog}: error: {message}\n")


def get_argument_parser() -> argparse.ArgumentParser:
    parser = OneLineParser(prog=PROG, description="Optimisation-based control of the Poppy humanoid's legs.")
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=OneLineParser)
    for name in COMMANDS:
        importlib.import_module(f"poppy_ctrl.cli.{name}").add_parser(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """The command line; ``argv`` None: ``sys.argv`` (the program itself, which then ends on the result)."""
    try:
        return _main(argv)
    finally:
        if argv is None and threading.current_thread() is threading.main_thread():
            # The outcome is decided: a Ctrl-C during the interpreter's shutdown would only print a traceback.
            signal.signal(signal.SIGINT, signal.SIG_IGN)


def _main(argv: list[str] | None) -> int:
    try:
        # Ctrl-C while the sub-commands' libraries are imported ends the process at once (nothing to save yet)
        with interrupt.exit_promptly(130, INTERRUPTED):
            args = get_argument_parser().parse_args(argv)
            import numpy as np  # imported here, not at the top: this module is what the entry point imports
        # Ctrl-C held up in native code ends the process at once; not in demo, which writes its index then
        prompt = interrupt.exit_promptly(130, INTERRUPTED) if args.command != "demo" else nullcontext()
        with prompt, warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore", RuntimeWarning)  # numpy overflow noise: results are checked instead
            return int(args.func(args) or 0)
    except PoppyCtrlError as e:
        print(f"{PROG} {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(INTERRUPTED, file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
