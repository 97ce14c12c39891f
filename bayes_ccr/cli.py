"""The ``bayes-ccr`` command.

Subcommands live in :mod:`bayes_ccr.commands` (one module per command, or per
pair of like commands) and are registered here, so this module stays an index.
Every command exits with status 2 and one line, ``error: <reason>``, on bad
input: its own checks call :func:`bayes_ccr.commands.common.fail`, and the
parser's usage errors (an unknown option, a value of the wrong type) are
printed the same way by :class:`OneLineErrors`.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from typing import Any

import typer
from typer.core import TyperGroup

from bayes_ccr.commands.calibrate import calibrate
from bayes_ccr.commands.data import inspect
from bayes_ccr.commands.demo import demo
from bayes_ccr.commands.fit import fit
from bayes_ccr.commands.fleet import fleet
from bayes_ccr.commands.forecast import forecast
from bayes_ccr.commands.loop import closed_loop, control
from bayes_ccr.commands.plant import simulate
from bayes_ccr.commands.report import report

__all__ = ["OneLineErrors", "app", "main"]


class OneLineErrors(TyperGroup):
    """The root group: usage errors as one ``error:`` line, exit status 2.

    Typer draws a usage error as a multi-line box under the usage text; a
    script reading stderr (or a person) wants the reason on one line, named
    like every other failure of the command.
    """

    def main(
        self,
        args: Sequence[str] | None = None,
        prog_name: str | None = None,
        complete_var: str | None = None,
        standalone_mode: bool = True,
        windows_expand_args: bool = True,
        **extra: Any,
    ) -> Any:
        kw: dict[str, Any] = {
            "args": args,
            "prog_name": prog_name,
            "complete_var": complete_var,
            "windows_expand_args": windows_expand_args,
            **extra,
        }
        if not standalone_mode:
            return super().main(standalone_mode=False, **kw)
        try:
            rv = super().main(standalone_mode=False, **kw)
        except typer.TyperException as exc:
            code = int(getattr(exc, "exit_code", 1))
            if type(exc).__name__ == "NoArgsIsHelpError":  # help, not an error
                exc.show()  # type: ignore[attr-defined]
                sys.exit(code)
            msg = " ".join(exc.format_message().split())
            ctx = getattr(exc, "ctx", None)
            hint = f" (see '{ctx.command_path} --help')" if ctx is not None else ""
            typer.echo(f"error: {msg}{hint}", err=True)
            sys.exit(code)
        except typer.Abort:
            typer.echo("error: aborted", err=True)
            sys.exit(1)
        sys.exit(rv if isinstance(rv, int) else 0)


app = typer.Typer(
    name="bayes-ccr",
    cls=OneLineErrors,
    help="Bayesian uncertainty quantification for CCR model predictive control.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
data_app = typer.Typer(help="Inspect and validate datasets.", no_args_is_help=True)
app.add_typer(data_app, name="data")
data_app.command("inspect")(inspect)

# The order here is the order of `bayes-ccr --help`.
app.command("simulate")(simulate)
app.command("demo")(demo)
app.command("fit")(fit)
app.command("forecast")(forecast)
app.command("control")(control)
app.command("closed-loop")(closed_loop)
app.command("report")(report)
app.command("calibrate")(calibrate)
app.command("fleet")(fleet)


def main() -> None:
    """Entry point of the console script."""
    app()


if __name__ == "__main__":  # pragma: no cover
    main()
