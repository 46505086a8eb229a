"""User-facing errors.

A :class:`TorchcalliError` is a mistake in what the user asked for (a missing
character, a corrupt data file, an impossible canvas). Command-line entry points
print its message on one line and exit with code 2; library code raises it with a
message that names what was wrong and how to fix it.
"""


class TorchcalliError(ValueError):
    """A user error: bad input, missing data, an impossible setting."""
