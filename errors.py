"""The errors muscleplan raises for its users, by type.

The command line turns exactly these into exit codes (``InputError``, ``InfeasibleError`` and
``OutputError``: exit 2 with their one-line message); anything else that escapes is a bug in
muscleplan (exit 1, "internal error, please report"). Library callers can catch them the same way.
``InputError`` is also a ``ValueError``, so code that caught ``ValueError`` keeps working.
"""

from __future__ import annotations


class MuscleplanError(Exception):
    """Base of every error muscleplan raises on purpose."""


class InputError(MuscleplanError, ValueError):
    """Bad input: a file, a field or an option value. The message names the file (or the option),
    the row/field and the value, and says what was expected."""


class InfeasibleError(MuscleplanError):
    """The task cannot be posed on this body, e.g. the muscles cannot hold the start pose."""


class OutputError(MuscleplanError):
    """An output path that muscleplan refuses to write (it would replace or delete something a
    user made) or cannot write (no permission, not a folder)."""
