"""The subcommand dispatch both command lines use (`rag3dsg ...` and `edge-agent ...`).

Each command parses its flags with shared/config.py `parse_cli`. `dispatch` turns what a command
ends with into an exit code: its return value; a parser's exit (`--help` 0, a usage error 2);
a user error (shared/errors.py `UserError`, or a missing, existing or forbidden path) as one
line `PROG COMMAND: error: ...` and 2. Any other exception is a bug: it propagates with its
traceback. `PROG --version` prints the installed package's version; a command name that is not
one gets the closest one suggested.
"""

from __future__ import annotations

import difflib
import sys
from typing import Callable, Mapping, Sequence

from shared.errors import UserError


Command = Callable[[Sequence[str]], int]

USER_ERRORS: tuple[type[BaseException], ...] = (UserError, FileExistsError, FileNotFoundError, PermissionError)
"""Printed as one line with exit code 2; everything else keeps its traceback."""


DISTRIBUTION = "rag3dsg"
"""The installed package both command lines come from (pyproject.toml's name)."""


def usage(prog: str, commands: Mapping[str, tuple[Command, str]]) -> str:
    width = max(len(name) for name in commands)
    lines = [f"usage: {prog} COMMAND [--help] [flags]", f"       {prog} --version", "", "commands:"]
    lines += [f"  {name:<{width}}  {text}" for name, (_, text) in commands.items()]
    return "\n".join(lines)


def version_line(prog: str) -> str:
    """`PROG VERSION`, from the installed package's metadata."""
    from importlib import metadata

    try:
        return f"{prog} {metadata.version(DISTRIBUTION)}"
    except metadata.PackageNotFoundError:  # run from a source tree that was never installed
        return f"{prog}: version unknown ({DISTRIBUTION} is not installed; pip install -e .)"


def _exit_code(code: object) -> int:
    """The process exit code `sys.exit(code)` would give."""
    if code is None:
        return 0
    if isinstance(code, int):
        return code
    print(code, file=sys.stderr)
    return 1


def dispatch(prog: str, commands: Mapping[str, tuple[Command, str]], argv: Sequence[str] | None = None) -> int:
    """Run `prog COMMAND args...`; return the process exit code (2 for a usage or user error).
    A reader that stops early (`rag3dsg build --help | head`) ends the output quietly."""
    import signal

    from shared.interrupts import interrupt_on

    previous = interrupt_on([signal.SIGINT])  # Ctrl-C, held while a capture file is being written
    try:
        return _dispatch(prog, commands, argv)
    except BrokenPipeError:
        import os

        # Python would print a traceback flushing stdout at exit; point it at /dev/null instead.
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 141  # 128 + SIGPIPE, as a shell reports it
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)


def _dispatch(prog: str, commands: Mapping[str, tuple[Command, str]], argv: Sequence[str] | None) -> int:
    args = list(sys.argv[1:] if argv is None else argv)
    if not args or args[0] in ("-h", "--help", "help"):
        print(usage(prog, commands))
        return 0
    if args[0] == "--version":
        print(version_line(prog))
        return 0
    name, rest = args[0], args[1:]
    if name not in commands:
        closest = difflib.get_close_matches(name, list(commands), n=1)
        if closest:
            print(f"{prog}: unknown command {name!r} (did you mean {closest[0]!r}?)", file=sys.stderr)
        else:
            print(f"{prog}: unknown command {name!r}\n\n{usage(prog, commands)}", file=sys.stderr)
        return 2
    try:
        return commands[name][0](rest)
    except SystemExit as exit_:  # the parser's --help or usage error
        return _exit_code(exit_.code)
    except USER_ERRORS as exc:
        message = " ".join(line.strip() for line in str(exc).splitlines() if line.strip())
        print(f"{prog} {name}: error: {message}", file=sys.stderr)
        return 2
