"""The errors that mean "the user asked for something that cannot be done".

Both command lines (shared/cli.py `dispatch`) print a `UserError` as one line, `PROG COMMAND:
error: ...`, and exit with code 2; every other exception is a bug and keeps its traceback. So
raise a UserError (or a subclass) where the cause is the user's input, and fix it by changing
that input: a flag or config value, a file or folder they named, a capture or dataset that is
missing pieces. Keep ValueError (and the other built-ins) for programming errors and for data a
caller is expected to catch, such as one undecodable message in a stream.

The subclasses are ValueErrors as well, so code and tests that catch ValueError around a
config or an input file go on catching them, and tyro reports one raised while it builds a
config from flags as a usage error.
"""

from __future__ import annotations

__all__ = ["UserError", "ConfigError", "InputError"]


class UserError(Exception):
    """A request that cannot be carried out as given; the message says what to change."""


class ConfigError(UserError, ValueError):
    """A configuration file, flag or value that cannot become the requested config."""


class InputError(UserError, ValueError):
    """An input the user named (a capture, a dataset, a key file) is not what it should be."""
