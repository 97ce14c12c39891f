"""The ``bayes-ccr`` command.

Subcommands live beside the code they drive and are registered here, so this
module stays an index. Every command exits with status 2 and one line,
``error: <reason>``, on bad input: its own checks call :func:`fail`, and the
parser's usage errors (an unknown option, a value of the wrong type) are
printed the same way by :class:`OneLineErrors`.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from typing import Any

import typer
from typer.core import TyperGroup

from bayes_ccr.commands.common import fail

__all__ = ["OneLineErrors", "app", "fail", "main"]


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


from bayes_ccr.data.cli import inspect as _data_inspect  # noqa: E402

data_app.command("inspect")(_data_inspect)


from bayes_ccr.plant.cli import simulate  # noqa: E402

app.command("simulate")(simulate)


from bayes_ccr.commands.calibrate import calibrate as _calibrate  # noqa: E402
from bayes_ccr.commands.demo import demo as _demo  # noqa: E402
from bayes_ccr.commands.fit import fit as _fit  # noqa: E402
from bayes_ccr.commands.fleet import fleet as _fleet  # noqa: E402
from bayes_ccr.commands.forecast import forecast as _forecast  # noqa: E402
from bayes_ccr.commands.loop import closed_loop as _closed_loop  # noqa: E402
from bayes_ccr.commands.loop import control as _control  # noqa: E402
from bayes_ccr.commands.report import report as _report  # noqa: E402

app.command("demo")(_demo)
app.command("fit")(_fit)
app.command("forecast")(_forecast)
app.command("control")(_control)
app.command("closed-loop")(_closed_loop)
app.command("report")(_report)
app.command("calibrate")(_calibrate)
app.command("fleet")(_fleet)


def main() -> None:
    """Entry point of the console script."""
    app()


if __name__ == "__main__":  # pragma: no cover
    main()
