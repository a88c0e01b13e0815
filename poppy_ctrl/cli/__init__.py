"""``poppy-ctrl``: the command line. Each sub-command lives in its own module of this package.

A sub-command module defines ``add_parser(subparsers)`` (registering its arguments and setting
``func``) and a ``run(args) -> int``. Every :class:`~poppy_ctrl.exceptions.PoppyCtrlError` becomes
exit code 2 with a one-line message on stderr and no traceback.

Start-up stays light: :func:`get_argument_parser` imports every sub-command module, so ``poppy-ctrl --help``,
``poppy-ctrl CMD --help`` and argument errors cost only what those modules import at their top.
A command module therefore imports, at its top, only the standard library, :mod:`poppy_ctrl.exceptions`,
:mod:`poppy_ctrl.model.params`, :mod:`poppy_ctrl.cli.common` and other light modules (none of which import
numpy, scipy, Pinocchio, CasADi, Placo, MuJoCo, Meshcat, ...); everything numerical is imported inside
``run()`` (and the helpers it calls). A new command module looks like this (``robot_io.player`` stands for
whichever heavy module does the work)::

    # poppy_ctrl/cli/play.py (the module docstring first, as in every command module)
    from __future__ import annotations

    import argparse
    from typing import TYPE_CHECKING

    from poppy_ctrl.cli.common import UNITS, check_files, check_range
    from poppy_ctrl.exceptions import InvalidInput

    if TYPE_CHECKING:  # for annotations only
        import numpy as np

    DEFAULT_RATE = 50.0  # [Hz] restated from poppy_ctrl.robot_io.player (imports numpy); checked by a test


    def add_parser(sub) -> None:
        p = sub.add_parser("play", help="...")
        p.add_argument("--rate", type=float, default=DEFAULT_RATE, help=f"... (default {DEFAULT_RATE:g})")
        p.set_defaults(func=run)


    def run(args: argparse.Namespace) -> int:
        import numpy as np

        from poppy_ctrl.robot_io.player import play

        ...

A default or a list of choices that lives in a heavy module is restated in the command module (as above) and
a test compares the two (tests/test_cli_startup.py). Add the module's name to :data:`COMMANDS`; the test there
fails if ``--help`` or an argument error of any command imports a numerical library. The imports inside
``run()`` happen inside :func:`poppy_ctrl.interrupt.exit_promptly` (see :func:`_main`; every command but
``demo``), so a Ctrl-C during them still ends the command at once with exit 130 and one line.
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
COMMANDS = ("fk", "ik", "demo", "swing", "walk", "view", "simulate", "play", "sweep")
# The optional dependencies (pyproject.toml's extras) by the top-level module a command imports from them.
EXTRA_OF_MODULE = {
    "mujoco": "sim",
    "quadprog": "qp",
    "osqp": "qp",
    "pink": "bench",
    "ikpy": "bench",
    "pypot": "robot",
    "serial": "robot",
    "bottle": "robot",
    "tornado": "robot",
    "cv2": "robot",
    "jupyterlab": "notebooks",
    "dask": "cluster",
    "distributed": "cluster",
    "pyarrow": "cluster",
}


def missing_extra(error: ModuleNotFoundError) -> str | None:
    """The one-line message for a missing optional dependency (naming its extra), or None for another module."""
    root = (error.name or "").split(".")[0]
    extra = EXTRA_OF_MODULE.get(root)
    if extra is None:
        return None
    return f"this needs the '{extra}' extra ({root} is not installed): pip install 'poppy_ctrl[{extra}]'"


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
    sub = parser.add_subparsers(dest="subcommand", required=True, parser_class=OneLineParser)  # walk has --command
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
        prompt = interrupt.exit_promptly(130, INTERRUPTED) if args.subcommand != "demo" else nullcontext()
        with prompt, warnings.catch_warnings(), np.errstate(all="ignore"):
            warnings.simplefilter("ignore", RuntimeWarning)  # numpy overflow noise: results are checked instead
            return int(args.func(args) or 0)
    except PoppyCtrlError as e:
        print(f"{PROG} {args.subcommand}: error: {e}", file=sys.stderr)
        return 2
    except ModuleNotFoundError as e:  # an optional dependency the command needs: name its extra, no traceback
        message = missing_extra(e)
        if message is None:
            raise
        print(f"{PROG} {args.subcommand}: error: {message}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(INTERRUPTED, file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
