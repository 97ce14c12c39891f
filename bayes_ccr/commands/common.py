"""What every command shares: --config TOML files, progress, thread limits."""

from __future__ import annotations

import json
import os
import sys
import time
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import typer

from bayes_ccr.jsonsafe import jsonable

__all__ = ["ConfigOption", "Progress", "fail", "limit_threads", "write_json"]


def fail(message: str) -> None:
    """Print a one-line reason to stderr and exit with status 2."""
    typer.echo(f"error: {' '.join(str(message).split())}", err=True)
    raise typer.Exit(code=2)


def limit_threads(n: int | None = None) -> None:
    """Pin torch and BLAS to ``n`` threads (default 1, or $BAYES_CCR_THREADS).

    Small dense algebra (ensemble updates, 100-row GP predictions) was measured
    tens of times slower with several threads on 2 shared cores.
    """
    n = int(os.environ.get("BAYES_CCR_THREADS", "1")) if n is None else n
    import torch
    from threadpoolctl import threadpool_limits

    torch.set_num_threads(n)
    threadpool_limits(n)


def _load_config(
    ctx: typer.Context, _param: typer.CallbackParam, value: Path | None
) -> Any:
    """Eager --config callback: a TOML table's keys become the option defaults."""
    if value is None:
        return None
    try:
        data = tomllib.loads(Path(value).read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise typer.BadParameter(f"cannot read {value}: {exc}") from exc
    name = ctx.command.name or ""
    table = data.get(name, data)  # [closed-loop] table, or a flat file
    params = {p.name for p in ctx.command.params}
    unknown = sorted(
        k
        for k in table
        if k.replace("-", "_") not in params and not isinstance(table[k], dict)
    )
    if unknown:
        raise typer.BadParameter(f"{value}: unknown option(s) {', '.join(unknown)}")
    ctx.default_map = {
        **(ctx.default_map or {}),
        **{k.replace("-", "_"): v for k, v in table.items() if not isinstance(v, dict)},
    }
    return value


def ConfigOption() -> Any:
    """The ``--config FILE.toml`` option: repeat a run exactly from a file."""
    return typer.Option(
        "--config",
        help="TOML file whose keys set this command's options (command-line wins).",
        callback=_load_config,
        is_eager=True,
        exists=True,
        dir_okay=False,
    )


class Progress:
    """A one-line progress report with ETA on stderr (plain text, log-friendly)."""

    def __init__(self, label: str, every: int = 1) -> None:
        self.label = label
        self.every = max(1, every)
        self.t0 = time.perf_counter()

    def __call__(self, done: int, total: int) -> None:
        if done % self.every and done != total:
            return
        el = time.perf_counter() - self.t0
        eta = el / done * (total - done) if done else float("nan")
        sys.stderr.write(
            f"\r{self.label}: {done}/{total} steps, {el:5.0f} s elapsed, "
            f"ETA {eta:5.0f} s"
        )
        if done == total:
            sys.stderr.write("\n")
        sys.stderr.flush()


def write_json(path: Path, obj: Any) -> Path:
    """JSON with NaN/inf as null."""

    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(jsonable(obj), indent=2, allow_nan=False))
    return path


ProgressFn = Callable[[int, int], None]
