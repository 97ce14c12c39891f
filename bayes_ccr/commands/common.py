"""What every command shares: --config TOML files, option checks, outputs, progress.

Every command validates all of its options before any expensive work (loading
weather, fitting, planning) and fails with one line, ``error: ...``, and exit
status 2 (:func:`fail`). Outputs are written under temporary names beside
their destination and renamed into place at the end (:func:`staged_dir`,
:func:`staged_file`), so a failed run leaves nothing half-written.
"""

from __future__ import annotations

import inspect
import json
import math
import os
import re
import shutil
import stat
import tempfile
import tomllib
import types
import typing
from collections.abc import Callable, Collection, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Any, NoReturn

import typer

from bayes_ccr.commands.progress import Progress  # terminal vs log output
from bayes_ccr.jsonsafe import jsonable
from inference.threads import pin_threads

__all__ = [
    "Config",
    "ConfigOption",
    "Progress",
    "check_choice",
    "check_count",
    "check_hour",
    "check_out_dir",
    "check_out_file",
    "check_span",
    "check_start",
    "cli_words",
    "fail",
    "limit_threads",
    "staged_dir",
    "staged_file",
    "write_json",
]

#: Python-API keyword -> the command-line option that does the same.
_API_WORDS = {
    "drop_invalid=True": "--drop-invalid",
    "time_column=False": "--time-column none",
    "time_column=NAME": "--time-column NAME",
}
_API_KEYWORD = re.compile(r"\b(date_format|time_column|base_year)=")


def cli_words(message: str) -> str:
    """Say a data-layer message in the command line's words (``--drop-invalid``)."""
    for api, cli in _API_WORDS.items():
        message = message.replace(api, cli)
    return _API_KEYWORD.sub(lambda m: "--" + m[1].replace("_", "-") + " ", message)


def fail(message: str) -> NoReturn:
    """Print a one-line reason to stderr and exit with status 2."""
    typer.echo(f"error: {cli_words(' '.join(str(message).split()))}", err=True)
    raise typer.Exit(code=2)


def limit_threads() -> None:
    """Pin torch and BLAS to $BAYES_CCR_THREADS threads (default 1).

    Small dense algebra was measured tens of times slower with several threads
    on 2 shared cores (see :mod:`inference.threads`).
    """
    pin_threads(int(os.environ.get("BAYES_CCR_THREADS", "1")))


# --- option checks (each fails with the option's name) -----------------------


def check_choice(option: str, value: str | None, choices: Collection[str]) -> None:
    """An option's value must be one of ``choices`` (None passes)."""
    if value is not None and value not in choices:
        fail(f"{option} must be one of {', '.join(choices)}, got {value!r}")


def check_count(option: str, value: int | None, minimum: int = 1) -> None:
    """An integer option must be at least ``minimum`` (None passes)."""
    if value is not None and value < minimum:
        fail(f"{option} must be an integer >= {minimum}, got {value}")


def check_span(option: str, value: float | None, *, unit: str = "days") -> None:
    """A length (days, hours) must be a positive finite number (None passes)."""
    if value is not None and not (math.isfinite(value) and value > 0):
        fail(f"{option} must be a positive finite number of {unit}, got {value}")


def check_hour(value: float) -> None:
    """``--hour`` is an hour of the day in [0, 24)."""
    if not (math.isfinite(value) and 0 <= value < 24):
        fail(f"--hour must lie in [0, 24), got {value}")


def check_start(value: str, option: str = "--start") -> str:
    """``MM-DD`` only (``1-15`` too), normalised to ``01-15``; anything else fails."""
    from bayes_ccr.data.timeindex import parse_month_day

    try:
        month, day = parse_month_day(value, option)
    except ValueError as exc:
        fail(str(exc))
    return f"{month:02d}-{day:02d}"


def _nearest_existing(path: Path) -> Path:
    p = path.absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def _check_writable(path: Path, option: str) -> None:
    """The nearest existing folder of ``path`` must take new files."""
    base = _nearest_existing(path.parent if not path.exists() else path)
    if not base.is_dir():
        fail(f"{option} {path}: {base} is a file, not a directory")
    # Mode bits as well as access(): root may write anywhere, but a folder
    # made read-only says the user wants nothing written there.
    mode = stat.S_IMODE(base.stat().st_mode)
    if not os.access(base, os.W_OK | os.X_OK) or not mode & 0o222:
        fail(f"{option} {path}: cannot write in {base} (read-only)")


def check_out_dir(out: Path, option: str = "--out") -> None:
    """An output directory: absent, or a directory; its place must be writable."""
    if out.exists() and not out.is_dir():
        fail(f"{option} {out} exists and is not a directory")
    _check_writable(out, option)


def check_out_file(
    out: Path, suffixes: tuple[str, ...] | None = None, option: str = "--out"
) -> None:
    """An output file: not a directory, with a known suffix, in a writable place."""
    if out.is_dir():
        fail(f"{option} {out} is a directory; give a file name")
    if suffixes is not None and out.suffix.lower() not in suffixes:
        fail(f"{option} must end in {' or '.join(suffixes)}, got {out.name!r}")
    _check_writable(out, option)


@contextmanager
def staged_dir(out: Path) -> Iterator[Path]:
    """A temporary folder whose files move into ``out`` when the block succeeds.

    The folder sits beside ``out`` (same file system, so each move is a
    rename); on an error it is removed and ``out`` is left as it was.
    """
    base = _nearest_existing(out.parent)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=base))
    try:
        yield tmp
        out.mkdir(parents=True, exist_ok=True)
        for item in sorted(tmp.rglob("*")):
            if item.is_file():
                target = out / item.relative_to(tmp)
                target.parent.mkdir(parents=True, exist_ok=True)
                os.replace(item, target)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


@contextmanager
def staged_file(out: Path) -> Iterator[Path]:
    """A temporary file name renamed to ``out`` when the block succeeds."""
    base = _nearest_existing(out.parent)
    fd, name = tempfile.mkstemp(prefix=f".{out.stem}.", suffix=out.suffix, dir=base)
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        out.parent.mkdir(parents=True, exist_ok=True)
        # mkstemp makes the file 0600; a finished output gets the mode any new
        # file would get (0666 less the umask), as the user expects of `> out`.
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)


def write_json(path: Path, obj: Any) -> Path:
    """JSON with NaN/inf as null, written under a temporary name and renamed."""
    path.parent.mkdir(parents=True, exist_ok=True)
    text = json.dumps(jsonable(obj), indent=2, allow_nan=False)
    with staged_file(path) as tmp:
        tmp.write_text(text)
    return path


# --- --config FILE.toml -------------------------------------------------------


def _base_type(hint: Any) -> Any:
    """``int | None`` -> int, ``list[str] | None`` -> list[str]."""
    if typing.get_origin(hint) in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        return args[0] if len(args) == 1 else hint
    return hint


def _check_value(key: str, value: Any, hint: Any, where: str) -> Any:
    """The TOML value for an option of type ``hint``, or a BadParameter."""
    kinds = {int: "an integer", float: "a number", bool: "true or false"}
    if typing.get_origin(hint) is list:
        items = value if isinstance(value, list) else [value]
        (inner,) = typing.get_args(hint)
        return [_check_value(key, v, inner, where) for v in items]
    if hint is bool:
        ok = isinstance(value, bool)
    elif hint is int:
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif hint is float:
        ok = isinstance(value, int | float) and not isinstance(value, bool)
    else:  # str, Path
        ok = isinstance(value, str)
    if not ok:
        want = kinds.get(hint, "a string")
        raise typer.BadParameter(f"{where}: {key} = {value!r} must be {want}")
    return float(value) if hint is float else value


def _load_config(
    ctx: typer.Context, _param: typer.CallbackParam, value: Path | None
) -> Any:
    """Eager --config callback: the file's options become the option defaults.

    A file may hold top-level keys (options of the command run) and tables
    named after commands (``[closed-loop]``); the command's own table and the
    top-level keys both apply. Every key must be an option of this command,
    under its flag name (``input``, ``heat-pump``) or its parameter name
    (``inputs``, ``heat_pump``), with a value of the option's type; tables of
    other commands are left to them. Anything else is refused, naming the key:
    a config applies fully or not at all.
    """
    if value is None:
        return None
    path = Path(value)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise typer.BadParameter(
            f"cannot read {path}: {' '.join(str(exc).split())}"
        ) from exc
    name = ctx.command.name or ""
    root = ctx.find_root().command
    commands = set(getattr(root, "commands", {})) or {name}
    top = {k: v for k, v in data.items() if not isinstance(v, dict)}
    tables = {k: v for k, v in data.items() if isinstance(v, dict)}
    for t in tables:
        if t not in commands:
            raise typer.BadParameter(
                f"{path}: [{t}] is not a bayes-ccr command (tables are named "
                f"after commands, e.g. [{name}])"
            )
    own = tables.get(name, {})
    if not top and name not in tables:
        raise typer.BadParameter(
            f"{path}: nothing for bayes-ccr {name}: no [{name}] table and no "
            f"top-level options (it has {', '.join(f'[{t}]' for t in tables)})"
        )
    for k, v in own.items():
        if isinstance(v, dict):
            raise typer.BadParameter(
                f"{path}: [{name}.{k}] is a table; options are plain keys"
            )
    twice = sorted(set(top) & set(own))
    if twice:
        raise typer.BadParameter(
            f"{path}: {', '.join(twice)} set both at the top level and in [{name}]"
        )
    hints = typing.get_type_hints(inspect.unwrap(ctx.command.callback))  # type: ignore[arg-type]
    aliases: dict[str, Any] = {}
    for p in ctx.command.params:
        if p.name is None or p.name == "config":
            continue
        aliases[p.name] = p
        for opt in p.opts:
            if opt.startswith("--"):
                aliases[opt[2:].replace("-", "_")] = p
    unknown = sorted(k for k in {**top, **own} if k.replace("-", "_") not in aliases)
    if unknown:
        raise typer.BadParameter(
            f"{path}: unknown option(s) {', '.join(unknown)} for bayes-ccr {name}"
        )
    values: dict[str, Any] = {}
    origin: dict[str, str] = {}
    for k, v in {**top, **own}.items():
        p = aliases[k.replace("-", "_")]
        if p.name in origin:
            raise typer.BadParameter(
                f"{path}: {origin[p.name]} and {k} both set --{p.name}"
            )
        origin[p.name] = k
        values[p.name] = _check_value(k, v, _base_type(hints[p.name]), str(path))
    ctx.default_map = {**(ctx.default_map or {}), **values}
    return value


def ConfigOption() -> Any:
    """The ``--config FILE.toml`` option: repeat a run exactly from a file."""
    return typer.Option(
        "--config",
        help=(
            "TOML file whose keys set this command's options, at the top level or "
            "in a table named after the command (command-line wins); every key "
            "must apply, or the run is refused."
        ),
        callback=_load_config,
        is_eager=True,
        exists=True,
        dir_okay=False,
    )


#: The ``--config`` parameter of a command: ``config: Config = None``.
Config = Annotated[Path | None, ConfigOption()]

ProgressFn = Callable[[int, int], None]
