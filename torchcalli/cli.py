"""Command-line plumbing shared by the scripts: argv quoting and user errors."""

from __future__ import annotations

import functools
import re
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import TypeVar

from torchcalli.errors import TorchcalliError

T = TypeVar("T")

_QUOTED = re.compile(r"""^(['"]).*\1$""", re.S)
_SWEEP = re.compile(r"^\w+\(.*\)$", re.S)


def _quote_list(value: str) -> str:
    parts = value.split(",")
    return ",".join(p if _QUOTED.match(p) or p == "" else f"'{p}'" for p in parts)


def quote_overrides(argv: Sequence[str], keys: Sequence[str] = ("char",)) -> list[str]:
    """Quote the values of string overrides before Hydra's lexer sees them.

    Hydra's override grammar rejects an unquoted non-ASCII value (``char=思``) and
    reads ``char=4e00`` as a float. Each comma-separated element of ``key=value``
    is wrapped in single quotes unless already quoted, so ``char=思`` becomes
    ``char='思'`` and the multirun sweep ``char=思,我`` becomes ``char='思','我'``.
    Sweep functions (``choice(...)``) and quoted values are left as they are.
    """
    out = []
    for arg in argv:
        m = re.match(r"^(\+{0,2})([\w.]+)=(.*)$", arg, re.S)
        if m and m.group(2) in keys and not _QUOTED.match(m.group(3)):
            value = m.group(3)
            if not _SWEEP.match(value):
                arg = f"{m.group(1)}{m.group(2)}={_quote_list(value)}"
        out.append(arg)
    return out


def check_group_choices(argv: Sequence[str], conf_dir: str | Path) -> None:
    """Refuse ``group=option`` where ``conf/<group>/<option>.yaml`` does not exist.

    Hydra reports an unknown option with a multi-line message and exit code 1;
    this names the options there are, on one line.
    """
    conf = Path(conf_dir)
    for arg in argv:
        m = re.match(r"^(?:\+{0,2})(\w+)=(.*)$", arg, re.S)
        if not m or not (conf / m.group(1)).is_dir():
            continue
        group, value = m.group(1), m.group(2)
        if _SWEEP.match(value):
            continue
        have = sorted(p.stem for p in (conf / group).glob("*.yaml"))
        for option in (v.strip("'\"") for v in value.split(",")):
            if option not in have:
                raise TorchcalliError(
                    f"no {group} option {option!r} in {conf / group}: use one of {', '.join(have)}"
                )


def prepare_argv(keys: Sequence[str] = ("char",), conf_dir: str | Path | None = None) -> None:
    """Prepare ``sys.argv`` for Hydra: quote string values, check group options.

    A wrong group option prints one line and exits with code 2.
    """
    sys.argv[1:] = quote_overrides(sys.argv[1:], keys)
    if conf_dir is not None:
        try:
            check_group_choices(sys.argv[1:], conf_dir)
        except TorchcalliError as exc:
            print(f"error: {exc}", file=sys.stderr)
            sys.exit(2)


def user_errors(fn: Callable[..., T]) -> Callable[..., T]:
    """Turn a :class:`TorchcalliError` into one line on stderr and exit code 2."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except TorchcalliError as exc:
            print(f"error: {exc}", file=sys.stderr)
            sys.exit(2)

    return wrapper
