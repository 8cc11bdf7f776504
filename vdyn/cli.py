"""The ``vdyn`` command. Subcommands come from the entry-point group ``vdyn.commands``: each is a
``register(subparsers)`` function that adds its parser and sets ``func(args) -> int``.

Errors of vdyn (:class:`~vdyn.errors.VdynError`) end with a one-line message and exit code 2
(configuration, bad input) instead of a traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from importlib.metadata import entry_points

from vdyn import __version__
from vdyn.errors import VdynError

GROUP = "vdyn.commands"


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="vdyn", description="Vertical dynamics estimation per wheel, over CAN and Zenoh.")
    parser.add_argument("--version", action="version", version=f"vdyn {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for ep in sorted(entry_points(group=GROUP), key=lambda e: e.name):
        try:
            register = ep.load()
        except Exception as err:  # a broken plugin must not hide the others
            print(f"vdyn: command \"{ep.name}\" is unavailable: {err}", file=sys.stderr)
            continue
        register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except VdynError as err:
        print(f"vdyn {args.command}: error: {err}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
