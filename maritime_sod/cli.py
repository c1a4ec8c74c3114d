"""The `maritime-sod` command line (also `python -m maritime_sod`).

Each subcommand lives in its own module under `maritime_sod.commands` and exposes `register(subparsers)`, which
adds a parser whose `func` default runs the command and returns an exit code.

Errors: every error is one line on stderr, `maritime-sod COMMAND: error: ...`, naming the option or file the user
wrote, with exit status 2 (argparse's convention, also for bad options); no traceback unless `--debug` is given
(anywhere on the command line). A closed output pipe (`maritime-sod evaluate ... | head -1`) ends the command
quietly; Ctrl-C prints one line and exits with 130. Exit statuses: `maritime_sod.outputs` (0 success, 1 some
inputs skipped, 2 error, 130 interrupted).
"""
from __future__ import annotations

import argparse
import importlib
import os
import sys
from typing import List, Optional

# Subcommand modules, in the order they are listed by --help.
COMMANDS: List[str] = [
    "train_detector",
    "average_weights",
    "calibrate_detector",
    "train_rescorer",
    "detect",
    "train_vae",
    "anomaly",
    "evaluate",
    "tile_dataset",
    "synth",
    "synth_video",
    "track",
    "export",
]


class _ArgumentParser(argparse.ArgumentParser):
    """argparse with one-line errors: `PROG: error: MESSAGE (see PROG --help)`, exit status 2."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f"{self.prog}: error: {' '.join(message.split())} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    from . import __version__

    parser = _ArgumentParser(
        prog="maritime-sod",
        description="Small-object detection in UAV images of the sea: DSS + sliced inference, VAE ROI proposal.",
    )
    parser.add_argument("--version", action="version", version=f"maritime_sod {__version__}")
    parser.add_argument("--debug", action="store_true", help="show the traceback of an error (any position)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_ArgumentParser)
    for name in COMMANDS:
        importlib.import_module(f"maritime_sod.commands.{name}").register(sub)
    parser.set_defaults(_subparsers=sub.choices)
    return parser


def _message(exc: BaseException) -> str:
    """One line for an exception: OS errors as `'FILE': reason`, our ValueErrors as they are, anything else
    (a bug) with its type and a pointer to --debug."""
    from .commands._common import one_line

    if isinstance(exc, OSError) and exc.strerror:
        if exc.filename and str(exc.filename) not in exc.strerror:
            return f"{str(exc.filename)!r}: {exc.strerror}"
        return " ".join(exc.strerror.split())
    if isinstance(exc, (ValueError, OSError)):
        return one_line(exc)
    return f"{type(exc).__name__}: {one_line(exc)} (an internal error; run with --debug for the traceback)"


def _quiet_stdout() -> None:
    """After a broken pipe: point stdout at /dev/null so that the interpreter's final flush stays quiet."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):
        pass


def main(argv: Optional[List[str]] = None) -> int:
    args_list = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in args_list
    args_list = [a for a in args_list if a != "--debug"]
    parser = build_parser()
    try:
        args, extra = parser.parse_known_args(args_list)
        if extra:  # reported by the subcommand's parser, so the message names the command
            sub = getattr(args, "_subparsers", {}).get(getattr(args, "command", None), parser)
            sub.error(f"unrecognized arguments: {' '.join(extra)}")
    except SystemExit as exc:  # --help, --version, bad options (already reported in one line)
        return int(exc.code or 0) if not isinstance(exc.code, str) else 2
    if getattr(args, "func", None) is None:
        parser.print_help()
        return 0 if not args_list else 2
    prefix = f"maritime-sod {args.command}"
    from .commands._common import running_command

    try:
        with running_command(args_list):  # what run.json and checkpoints record as the command
            code = int(args.func(args) or 0)
        sys.stdout.flush()  # a closed pipe shows here, inside the handler below, not at interpreter exit
        return code
    except KeyboardInterrupt:
        if debug:
            raise
        print(f"{prefix}: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        _quiet_stdout()
        return 0
    except Exception as exc:  # noqa: BLE001 - the CLI's one-line error policy
        if debug:
            raise
        try:
            print(f"{prefix}: error: {_message(exc)}", file=sys.stderr)
        except BrokenPipeError:
            pass
        return 2
