"""The ``rvd`` command.

Subcommands come from two places:

* rvd's own (label, label-quality, train, evaluate), listed in ``_BUILTIN_MODULES``;
* the harness (scenarios, traffic, simulate, run), registered through the
  ``rvd.commands`` entry-point group in pyproject.toml, so that this package never
  imports ``sim`` or ``sensors`` (docs/architecture.md, "The packages and the arrows").

Each command module exposes ``register(subparsers)`` which adds one parser and sets
``func`` to a callable taking the parsed namespace and returning an exit code.
A :class:`rvd.errors.UserError` is printed as one line, with no traceback. An ``OSError`` that reaches
here (a file the command could not write or read that no writer named itself) is printed the same way,
``rvd CMD: error: FILENAME: STRERROR``, with exit status 1: the safety net behind the writers of
:mod:`rvd.atomic` and :mod:`rvd.manifest`, which raise :class:`rvd.errors.OutputError` naming the path.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence
from importlib.metadata import entry_points

from rvd import __version__, interrupts
from rvd.errors import UserError
from rvd.locks import set_running_command

_BUILTIN_MODULES: tuple[str, ...] = (
    "rvd.commands.label",
    "rvd.commands.label_quality",
    "rvd.commands.train",
    "rvd.commands.evaluate",
)


def _register_all(subparsers: argparse._SubParsersAction) -> list[str]:
    """Register every available command; return the ones that could not be loaded."""
    missing: list[str] = []
    for name in _BUILTIN_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name == name:  # the command is not written yet
                continue
            raise
        module.register(subparsers)
    for ep in sorted(entry_points(group="rvd.commands"), key=lambda e: e.name):
        try:
            register = ep.load()
        except ModuleNotFoundError as exc:
            if exc.name != ep.module:  # a dependency of the harness is missing
                missing.append(f"{ep.name} ({exc.name} is not installed)")
            continue
        register(subparsers)
    return missing


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="rvd",
        description="Distant vehicle detection using radar and vision, with its simulation harness.",
    )
    parser.add_argument("--version", action="version", version=f"rvd {__version__}")
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    parser.set_defaults(_missing=_register_all(subparsers))
    return parser


def _os_error_line(exc: OSError) -> str:
    """``FILENAME: STRERROR`` (``FILENAME -> FILENAME2`` for a rename) of an OS error, on one line."""
    reason = exc.strerror or str(exc) or type(exc).__name__
    if exc.filename is None:
        return reason.replace("\n", " ")
    where = f"{exc.filename} -> {exc.filename2}" if exc.filename2 is not None else str(exc.filename)
    return f"{where}: {reason}".replace("\n", " ")


def main(argv: Sequence[str] | None = None) -> int:
    """Run one command; its exit status. Ctrl-C at any moment, the imports included, is 130 (rvd.interrupts)."""
    with interrupts.handling():
        try:  # the commands' imports take a second or more: a Ctrl-C meanwhile is an interrupt like any other
            parser = build_parser()
            args = parser.parse_args(argv)
        except KeyboardInterrupt:
            print("rvd: interrupted", file=sys.stderr)
            return 130
        except BaseException:  # an import cut by the interrupt fails later as another error (ImportError)
            if interrupts.received():
                print("rvd: interrupted", file=sys.stderr)
                return 130
            raise
        if not getattr(args, "func", None):
            parser.print_help()
            for line in args._missing:
                print(f"unavailable: {line}", file=sys.stderr)
            return 2
        code = _run(args)
        try:
            late = interrupts.pending()
        except KeyboardInterrupt:
            late = True
        if code != 130 and late:  # one that a finaliser swallowed: the run went on to its end
            print(f"rvd {args.command}: interrupted", file=sys.stderr)
            return 130
        return code


def _run(args: argparse.Namespace) -> int:
    set_running_command(args.command)
    try:
        return int(args.func(args) or 0)
    except UserError as exc:
        print(f"rvd {args.command}: error: {exc}", file=sys.stderr)
        return exc.exit_code
    except OSError as exc:  # the safety net: a file no writer named itself (rvd.errors.OutputError)
        print(f"rvd {args.command}: error: {_os_error_line(exc)}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"rvd {args.command}: interrupted", file=sys.stderr)
        return 130
    finally:
        set_running_command(None)


def entry() -> None:
    """The ``rvd`` executable (and ``python -m rvd``): :func:`main`'s status, exactly (rvd.interrupts.exit_with)."""
    try:
        code = main()
    except SystemExit as exc:  # argparse's --help, --version and usage errors
        if exc.code is not None and not isinstance(exc.code, int):
            print(exc.code, file=sys.stderr)
        code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    interrupts.exit_with(code)


if __name__ == "__main__":
    entry()
