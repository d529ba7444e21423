"""``intent-decision``: the one command-line entry point, with sub-commands.

Each sub-command lives next to the code it drives and registers itself through a
``register(subparsers)`` function; this module only collects them.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from intent_decision import __version__

#: Modules that contribute sub-commands (each defines ``register(subparsers)``).
COMMAND_MODULES: tuple[str, ...] = (
    "intent_decision.evaluation.commands",  # evaluate, render
    "intent_decision.learning.commands",  # train, plot
    "intent_decision.distributed.reproduce",  # reproduce
    "intent_decision.distributed.sweep",  # sweep
    "intent_decision.ros.commands",  # stack, record, replay
    "intent_decision.export",  # export (ONNX)
)


class CliError(Exception):
    """An error to report as one line on stderr, exiting with status 2."""


def build_parser() -> argparse.ArgumentParser:
    """The full argument parser with every sub-command registered."""
    parser = argparse.ArgumentParser(
        prog="intent-decision",  # also under ``python -m intent_decision``
        description=(
            "Integrated intention prediction (spectrum attention net) and decision-making "
            "(PPO) for autonomous driving: train, evaluate, render, reproduce the paper's "
            "table, and run the ROS 2 stack."
        ),
    )
    parser.add_argument(
        "--version", action="version", version=f"%(prog)s {__version__}", help="print the version"
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(subparsers)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Parse ``argv`` and run the chosen sub-command; returns the exit status."""
    if (sys.argv[1:] if argv is None else list(argv)) == ["--version"]:
        print(f"intent-decision {__version__}")  # without importing the sub-commands
        return 0
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (CliError, ValueError, FileNotFoundError) as exc:
        message = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        print(f"intent-decision {args.command}: error: {message}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
