"""``stereovs`` console entry point: discovers the sub-command modules of :mod:`stereovs.cli`.

A sub-command module defines ``register(subparsers)``, which adds its parser and sets
``func=callable(args) -> int`` as a default.

The one error boundary of the command line (:func:`main`): every expected failure is one line
``stereovs: error: …`` on stderr and an exit code, never a traceback —

- :class:`stereovs.errors.StereovsError` (bad input, bad files: the message names the file,
  the key and the value) → exit 2;
- ``OSError`` (a file or folder that cannot be read or written) → exit 2 naming the path;
- ``KeyboardInterrupt`` (Ctrl-C) → ``stereovs: interrupted``, exit 130;
- ``RecursionError``/``MemoryError`` (input far outside any bound the readers know) → exit 2.

Anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import os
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
    try:
        return _main(argv)
    except KeyboardInterrupt:  # while parsing or importing, before the command runs
        print("\nstereovs: interrupted", file=sys.stderr)
        return 130


def _main(argv: list[str] | None) -> int:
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
        return _error(str(exc))
    except FileNotFoundError as exc:
        return _error(f"file not found: {exc.filename}")
    except BrokenPipeError:  # stdout closed by the reader (`stereovs … | head`): not an error of ours
        with contextlib.suppress(OSError):
            os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141
    except OSError as exc:
        from stereovs.cli.outdir import os_error_message

        return _error(os_error_message(exc))
    except KeyboardInterrupt:
        print("\nstereovs: interrupted", file=sys.stderr)
        return 130
    except RecursionError:
        return _error("input nested too deep")
    except MemoryError:
        return _error("out of memory: the input asks for more than this machine has (lower the runs, points or sizes)")


def _error(message: str) -> int:
    print(f"stereovs: error: {message}", file=sys.stderr)
    return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
