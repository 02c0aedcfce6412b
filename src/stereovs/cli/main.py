"""``stereovs`` console entry point: discovers the sub-command modules of :mod:`stereovs.cli`.

A sub-command module defines ``register(subparsers)``, which adds its parser and sets
``func=callable(args) -> int`` as a default. Errors derived from
:class:`stereovs.errors.StereovsError` (bad input, bad files) print ``stereovs: error: …``
and exit with code 2.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys

import stereovs.cli as _cli_pkg
from stereovs.errors import StereovsError


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="stereovs", description="Stereo visual servoing from straight lines (Alkhalil 2012)."
    )
    parser.add_argument("--version", action="store_true", help="print the version and exit")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for info in sorted(pkgutil.iter_modules(_cli_pkg.__path__), key=lambda m: m.name):
        if info.name in {"main"} or info.name.startswith("_"):
            continue
        mod = importlib.import_module(f"stereovs.cli.{info.name}")
        if hasattr(mod, "register"):
            mod.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.version:
        from stereovs import __version__

        print(__version__)
        return 0
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except StereovsError as exc:
        print(f"stereovs: error: {exc}", file=sys.stderr)
        return 2
    except FileNotFoundError as exc:
        print(f"stereovs: error: file not found: {exc.filename}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
