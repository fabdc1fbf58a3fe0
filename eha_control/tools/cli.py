"""./eha.sh's Python subcommands: parse the command line, hand it to the subcommand's module
(eha_control/tools/commands); bad input is one line and exit 2."""
from __future__ import annotations

import sys

from eha_control.config import ConfigError
from eha_control.tools.commands import COMMANDS
from eha_control.tools.errors import OneLineParser


def main(argv: list[str] | None = None) -> int:
    """./eha.sh's Python subcommands; a bad parameters file or bag is one line on stderr and exit 2."""
    argv = sys.argv[1:] if argv is None else argv
    try:
        return dispatch(argv)
    except ConfigError as exc:
        print(f"eha.sh {argv[0] if argv else ''}: {exc}", file=sys.stderr)
        return 2


def dispatch(argv: list[str]) -> int:
    """Parse `argv` with every subcommand's parser and run the one it names; its exit code."""
    ap = OneLineParser(prog="eha.sh")
    sub = ap.add_subparsers(dest="cmd", required=True)
    for command in COMMANDS.values():
        command.add_parser(sub)
    own = COMMANDS.get(argv[0]) if argv else None
    if own is not None and getattr(own, "OWN_PARSER", False):
        return own.main(argv[1:])
    args = ap.parse_args(argv)
    return COMMANDS[args.cmd].main(args)


if __name__ == "__main__":
    raise SystemExit(main())
