"""``poppy-ctrl``: the command line. Each sub-command lives in its own module of this package.

A sub-command module defines ``add_parser(subparsers)`` (registering its arguments and setting
``func``) and a ``run(args) -> int``. Every :class:`~poppy_ctrl.exceptions.PoppyCtrlError` becomes
exit code 2 with a one-line message on stderr and no traceback.
"""

from __future__ import annotations

import argparse
import importlib
import re
import sys

from poppy_ctrl import __version__
from poppy_ctrl.exceptions import PoppyCtrlError

PROG = "poppy-ctrl"
# Sub-command modules, in the order --help lists them.
COMMANDS = ("fk", "ik", "demo", "swing", "walk", "view", "simulate")


class OneLineParser(argparse.ArgumentParser):
    """argparse with a one-line error message (exit 2) instead of usage + message.

    Values that start with a minus and a digit (``--q -0.1,0,0.5,0,0``) are read as values, not options:
    argparse would only do so for a single negative number. No option of ours starts with ``-<digit>``.
    """

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = re.compile(r"^-\.?\d")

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
    parser = get_argument_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except PoppyCtrlError as e:
        print(f"{PROG} {args.command}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
