"""Command-line plumbing shared by the scripts: argv quoting and user errors."""

from __future__ import annotations

import dataclasses
import functools
import gc
import os
import re
import sys
import types
import typing
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TypeVar

from torchcalli.errors import TorchcalliError, first_line

T = TypeVar("T")

_QUOTED = re.compile(r"""^(['"]).*\1$""", re.S)
#: A sweep or other function call in an override value: ``choice(a,b)``, ``range(1,3)``.
_CALL = re.compile(r"^(\w+)\((.*)\)$", re.S)


def _split(value: str) -> list[str]:
    """``value`` split at its top-level commas (not inside quotes, brackets or calls)."""
    parts, depth, quote, start = [], 0, None, 0
    for i, ch in enumerate(value):
        if quote:
            quote = None if ch == quote else quote
        elif ch in "'\"":
            quote = ch
        elif ch in "([{":
            depth += 1
        elif ch in ")]}":
            depth -= 1
        elif ch == "," and depth == 0:
            parts.append(value[start:i])
            start = i + 1
    return [*parts, value[start:]]


def _quote_list(value: str, always: bool) -> str:
    return ",".join(_quote_element(part, always) for part in _split(value))


def _quote_element(element: str, always: bool) -> str:
    """One element of a value, quoted when ``always`` or when it holds non-ASCII text.

    Sweeps (``choice(思,我)``) and lists (``[a,b]``) are quoted element by element;
    quoted elements and keyword arguments (``range(start=1)``) are left as they are.
    """
    text = element.strip()
    if text == "" or _QUOTED.match(text):
        return element
    call = _CALL.match(text)
    if call and call.group(1) == "choice" and not re.search(r"\w+=", call.group(2)):
        if always or not text.isascii():  # Hydra hands each choice to its job unquoted
            return _quote_list(call.group(2), always)  # the same sweep: a,b
    if call:
        return f"{call.group(1)}({_quote_list(call.group(2), always)})"
    if text.startswith("[") and text.endswith("]"):
        return f"[{_quote_list(text[1:-1], always)}]"
    if re.match(r"^\w+=", text) or not (always or not text.isascii()):
        return element
    mark = next((q for q in "'\"" if q not in text), None)
    return element if mark is None else f"{mark}{text}{mark}"


def quote_overrides(argv: Sequence[str], keys: Sequence[str] = ("char",)) -> list[str]:
    """Quote the values of overrides before Hydra's lexer sees them.

    Hydra's override grammar rejects an unquoted non-ASCII value (``char=思``,
    ``data.source=/data/数据/graphics.txt``) and reads ``char=4e00`` as a float.
    Every comma-separated element of a string setting named in ``keys`` is wrapped
    in single quotes unless already quoted, and in any other setting each element
    that holds non-ASCII text: ``char=思`` becomes ``char='思'``, the multirun sweep
    ``char=思,我`` becomes ``char='思','我'``, and so does ``char=choice(思,我)``
    (Hydra would hand each choice to its job unquoted).
    """
    out = []
    for arg in argv:
        m = re.match(r"^(\+{0,2})([\w.]+)=(.*)$", arg, re.S)
        if m and not _QUOTED.match(m.group(3)):
            value = _quote_list(m.group(3), always=m.group(2) in keys)
            arg = f"{m.group(1)}{m.group(2)}={value}"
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
        if _CALL.match(value):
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


def check_override_keys(
    argv: Sequence[str], schema: type, hints: Mapping[str, str] | None = None
) -> None:
    """Refuse ``a.b.c=value`` where ``a.b.c`` is not a setting of the dataclass ``schema``.

    Hydra refuses an unknown key with a multi-line message and exit code 1; this
    names the settings there are, on one line. ``+key=`` and ``++key=`` (Hydra's
    way to add a key) are checked too: the app reads only its schema, so an added
    key would be ignored. Keys under a field that is not a dataclass (``Any``,
    dicts) and Hydra's own are left to Hydra. ``hints`` adds a word to the refusal of a
    key a user may bring from another job.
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
                key = ".".join(parts[: i + 1])
                hint = f" ({hints[key]})" if hints and key in hints else ""
                raise TorchcalliError(
                    f"unknown setting {key}{hint}: {where} has {', '.join(sorted(known))}"
                )
            node = _field_type(node, part)


def prepare_argv(
    keys: Sequence[str] = ("char",),
    conf_dir: str | Path | None = None,
    schema: type | None = None,
    hints: Mapping[str, str] | None = None,
) -> None:
    """Prepare ``sys.argv`` for Hydra: quote string values, check group options and keys.

    A wrong group option or an unknown setting of ``schema`` prints one line and
    exits with code 2. From here on, Ctrl-C before the job starts prints one line.
    """
    sys.excepthook = _interrupted
    sys.argv[1:] = quote_overrides(sys.argv[1:], keys)
    try:
        if conf_dir is not None:
            check_group_choices(sys.argv[1:], conf_dir)
        if schema is not None:
            check_override_keys(sys.argv[1:], schema, hints)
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
    """Turn a :class:`TorchcalliError` into one line on stderr and exit code 2, Ctrl-C into
    one line and exit code 130."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except TorchcalliError as exc:
            print(f"error: {exc}", file=sys.stderr)
            sys.exit(2)
        except KeyboardInterrupt as exc:
            print(f"error: {str(exc) or 'interrupted (Ctrl-C)'}", file=sys.stderr)
            sys.exit(130)

    return wrapper


def _hydra_message(exc: BaseException) -> str:
    from hydra.errors import OverrideParseException

    if isinstance(exc, OverrideParseException):
        return (
            f"cannot parse the overrides: {first_line(exc)} (the grammar: "
            "https://hydra.cc/docs/advanced/override_grammar/basic/)"
        )
    if isinstance(exc, OSError) and exc.filename is not None:
        return f"{exc.strerror or first_line(exc)}: {exc.filename}"
    cause = exc.__cause__
    return first_line(exc) + (f": {first_line(cause)}" if cause is not None else "")


def run_hydra(main: Callable[[], object]) -> None:
    """Call a ``@hydra.main`` function; Hydra's own errors print one line and exit 2.

    Hydra prints its errors (a bad override, a value of the wrong type, a run
    directory it cannot make) on several lines and exits with code 1. Here Hydra
    raises them (``HYDRA_FULL_ERROR``) and each becomes one line. Other exceptions
    are not user errors and keep their traceback.

    The objects alive by now, most of them the imported modules' (torch's), are
    frozen out of the garbage collector (:func:`gc.freeze`), so that its full
    collections during the job and at exit no longer walk them.
    """
    from hydra.errors import HydraException
    from omegaconf.errors import OmegaConfBaseException

    os.environ["HYDRA_FULL_ERROR"] = "1"
    gc.freeze()
    try:
        main()
    except (HydraException, OmegaConfBaseException, OSError) as exc:
        print(f"error: {_hydra_message(exc)}", file=sys.stderr)
        sys.exit(2)


def _interrupted(kind, value, tb) -> None:
    """``sys.excepthook``: Ctrl-C before a job starts (while torch imports) is one line."""
    if issubclass(kind, KeyboardInterrupt):
        print("error: interrupted (Ctrl-C)", file=sys.stderr)
    else:
        sys.__excepthook__(kind, value, tb)


#: The console commands (``pyproject.toml``'s ``[project.scripts]``) and their scripts.
COMMANDS = {
    "torchcalli-optimize": "optimize.py",
    "torchcalli-simulate": "simulate.py",
    "torchcalli-calibrate": "calibrate.py",
    "torchcalli-robot": "robot.py",
    "torchcalli-write-twin": "write_twin.py",
    "torchcalli-diagnose": "diagnose.py",
    "torchcalli-validate": "validate_sim2real.py",
    "torchcalli-dataset": "dataset.py",
}


def script_path(name: str) -> Path:
    """``scripts/<name>`` of the repository, or of an installed package (``torchcalli/scripts``,
    beside its ``conf/``)."""
    package = Path(__file__).resolve().parent
    for folder in (package / "scripts", package.parent / "scripts"):
        if (folder / name).is_file():
            return folder / name
    raise TorchcalliError(f"no {name} beside {package}: reinstall torchcalli (pip install .)")


def main() -> None:
    """A console command: runs its script, ``torchcalli-optimize char=思`` as
    ``python scripts/optimize.py char=思``."""
    import runpy

    command = Path(sys.argv[0]).name
    if command not in COMMANDS:
        print(
            f"error: {command} is not a torchcalli command: {', '.join(COMMANDS)}", file=sys.stderr
        )
        sys.exit(2)
    try:
        script = script_path(COMMANDS[command])
    except TorchcalliError as exc:
        print(f"error: {exc}", file=sys.stderr)
        sys.exit(2)
    sys.argv[0] = str(script)
    runpy.run_path(str(script), run_name="__main__")
