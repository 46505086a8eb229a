"""User-facing errors.

A :class:`TorchcalliError` is a mistake in what the user asked for (a missing
character, a corrupt data file, an impossible canvas). Command-line entry points
print its message on one line and exit with code 2; library code raises it with a
message that names what was wrong and how to fix it.
"""


class TorchcalliError(ValueError):
    """A user error: bad input, missing data, an impossible setting."""


def first_line(exc: BaseException) -> str:
    """The first line of an exception's message, or its type's name when it has none."""
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


class Interrupted(KeyboardInterrupt):
    """Ctrl-C during a job, with what was left undone; entry points exit with code 130."""
