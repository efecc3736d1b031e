"""``flexjoint``: the umbrella command line.

Each subcommand lives with the code it drives; this module only parses and dispatches, and turns
configuration errors into a clear message and exit code 2 (no traceback).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable, Sequence

from flexjoint_common.schema import ConfigError

__all__ = ["main"]

# a subcommand: (help, function adding its arguments, function running it -> exit status)
Command = tuple[str, Callable[[argparse.ArgumentParser], None], Callable[[argparse.Namespace], int]]


def _commands() -> dict[str, Command]:
    from flexjoint_tools.commands import COMMANDS

    return COMMANDS


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The parser of every subcommand, or of ``only`` (the others' modules stay unimported)."""
    parser = argparse.ArgumentParser(
        prog="flexjoint",
        description="Flexible-joint arm with unilateral constraints: Moreau-Jean simulator and "
        "the passivity-based switching controller of Morarescu & Brogliato.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name, (help_, add_args, run) in _commands().items():
        if only is not None and name != only:
            continue
        p = sub.add_parser(name, help=help_, description=help_)
        add_args(p)
        p.set_defaults(run=run)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    only = argv[0] if argv and argv[0] in _commands() else None
    parser = build_parser(only)
    args = parser.parse_args(argv)
    if getattr(args, "run", None) is None:
        parser.print_help()
        return 0
    try:
        return int(args.run(args) or 0)
    except ConfigError as exc:
        print(f"flexjoint {args.command}: configuration error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 130
    except Exception as exc:
        # a bag that cannot be read (flexjoint_bag's BagError, checked without importing the
        # bag package: most commands never load it): one line, exit 2
        errors = sys.modules.get("flexjoint_bag.errors")
        if errors is None or not isinstance(exc, errors.BagError):
            raise
        print(f"flexjoint {args.command}: {' '.join(str(exc).split())}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # output piped into e.g. `head`: not an error of the run
        sys.stderr.close()
        return 0


if __name__ == "__main__":
    sys.exit(main())
