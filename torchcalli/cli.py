"""Command-line plumbing shared by the scripts: argv quoting and user errors."""

from __future__ import annotations

import dataclasses
import functools
import re
import sys
import types
import typing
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


def _field_type(schema: type, name: str):
    hint = typing.get_type_hints(schema)[name]
    args = [a for a in typing.get_args(hint) if a is not type(None)]
    return args[0] if typing.get_origin(hint) in (typing.Union, types.UnionType) else hint


def check_override_keys(argv: Sequence[str], schema: type) -> None:
    """Refuse ``a.b.c=value`` where ``a.b.c`` is not a setting of the dataclass ``schema``.

    Hydra refuses an unknown key with a multi-line message and exit code 1; this
    names the settings there are, on one line. ``+key=`` and ``++key=`` (Hydra's
    way to add a key) are checked too: the app reads only its schema, so an added
    key would be ignored. Keys under a field that is not a dataclass (``Any``,
    dicts) and Hydra's own are left to Hydra.
    """
    for arg in argv:
        m = re.match(r"^\+{0,2}([\w.]+)=", arg)
        if not m or m.group(1).split(".")[0] == "hydra":
            continue
        node, parts = schema, m.group(1).split(".")
        for i, part in enumerate(parts):
            if not dataclasses.is_dataclass(node):
                break
            known = {f.name for f in dataclasses.fields(node)} - {"defaults"}
            if part not in known:
                where = ".".join(parts[:i]) or "the top level"
                raise TorchcalliError(
                    f"unknown setting {'.'.join(parts[: i + 1])}: {where} has "
                    f"{', '.join(sorted(known))}"
                )
            node = _field_type(node, part)


def prepare_argv(
    keys: Sequence[str] = ("char",),
    conf_dir: str | Path | None = None,
    schema: type | None = None,
) -> None:
    """Prepare ``sys.argv`` for Hydra: quote string values, check group options and keys.

    A wrong group option or an unknown setting of ``schema`` prints one line and
    exits with code 2.
    """
    sys.argv[1:] = quote_overrides(sys.argv[1:], keys)
    try:
        if conf_dir is not None:
            check_group_choices(sys.argv[1:], conf_dir)
        if schema is not None:
            check_override_keys(sys.argv[1:], schema)
    except TorchcalliError as exc:
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(2)


#: Hydra settings of a job that writes only its own outputs: no run folder, no log file.
QUIET = (
    "hydra.run.dir=.",
    "hydra.output_subdir=null",
    "hydra/job_logging=none",
    "hydra/hydra_logging=none",
)


def quiet_hydra() -> None:
    """Put :data:`QUIET` in front of ``sys.argv``'s overrides, unless the user set them."""
    given = {arg.split("=")[0] for arg in sys.argv[1:]}
    sys.argv[1:1] = [o for o in QUIET if o.split("=")[0] not in given]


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
