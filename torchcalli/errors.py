"""User-facing errors.

A :class:`TorchcalliError` is a mistake in what the user asked for (a missing
character, a corrupt data file, an impossible canvas). Command-line entry points
print its message on one line and exit with code 2; library code raises it with a
message that names what was wrong and how to fix it.

A check that reads a tensor's values (NaN, Inf, a sign) makes the host wait for
the device. Such checks go through :func:`all_true`, which :func:`value_checks`
turns off: the optimiser's inner loop runs without them (``check=False`` of
:func:`~torchcalli.simulate.render_points`), its start checked once at the entry.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from contextvars import ContextVar

_CHECK_VALUES: ContextVar[bool] = ContextVar("torchcalli_check_values", default=True)


class TorchcalliError(ValueError):
    """A user error: bad input, missing data, an impossible setting."""


def first_line(exc: BaseException) -> str:
    """The first line of an exception's message, or its type's name when it has none."""
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


@contextmanager
def value_checks(enabled: bool) -> Iterator[None]:
    """Within it, :func:`all_true` reads tensor values (enabled) or passes unread."""
    token = _CHECK_VALUES.set(bool(enabled))
    try:
        yield
    finally:
        _CHECK_VALUES.reset(token)


def all_true(flags) -> bool:
    """``bool(flags.all())`` for a bool tensor; True without reading it inside
    ``value_checks(False)`` and under torch.func.vmap, where values cannot steer
    Python (the unbatched call checks them)."""
    if not _CHECK_VALUES.get():
        return True
    try:
        return bool(flags.all())
    except RuntimeError:
        return True


class Interrupted(KeyboardInterrupt):
    """Ctrl-C during a job, with what was left undone; entry points exit with code 130."""
