"""What the sub-commands of ``intent-decision`` share in building their parsers.

A sub-command is a :class:`Command` (its name, help, description, the function adding its
options and the one running it); :func:`add_commands` adds commands to the CLI, each a
parser of its own. :func:`forwarded` hands parsed options on to a function by name, and
:func:`check_workers` is the check of every ``--workers`` option.

Imports nothing of the package: every layer's ``commands`` module uses it, and ``--help``
stays fast.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class Command:
    """One sub-command: ``intent-decision NAME ...``."""

    name: str
    help: str
    """The line in ``intent-decision --help``."""
    description: str
    """The paragraph of ``intent-decision NAME --help``."""
    arguments: Callable[[argparse.ArgumentParser], None]
    """Adds the command's options to its parser."""
    run: Callable[[argparse.Namespace], int]
    """Runs the command on the parsed options; returns the exit status."""
    show_defaults: bool = False
    """The help lists every option's default (``ArgumentDefaultsHelpFormatter``)."""


def add_commands(subparsers: argparse._SubParsersAction, *commands: Command) -> None:
    """Add each of ``commands`` (in this order) as a parser of ``subparsers``, its
    ``func`` default the command's :attr:`Command.run`."""
    for command in commands:
        parser = subparsers.add_parser(
            command.name,
            help=command.help,
            description=command.description,
            formatter_class=(
                argparse.ArgumentDefaultsHelpFormatter
                if command.show_defaults
                else argparse.HelpFormatter
            ),
        )
        command.arguments(parser)
        parser.set_defaults(func=command.run)


def forwarded(args: argparse.Namespace, *names: str, **renamed: str) -> dict[str, Any]:
    """Keyword arguments from parsed options: ``name=args.name`` for each of ``names``,
    ``key=args.<attribute>`` for each ``key=attribute`` of ``renamed``."""
    return {
        **{name: getattr(args, name) for name in names},
        **{key: getattr(args, attribute) for key, attribute in renamed.items()},
    }


def check_workers(workers: int) -> int:
    """``workers`` if it is at least 1, else the one-line ``ValueError`` of ``--workers``."""
    if workers < 1:
        raise ValueError(f"--workers must be >= 1, got {workers}")
    return workers
