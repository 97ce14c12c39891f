"""The ``bayes-ccr`` command.

Subcommands live beside the code they drive and are registered here, so this
module stays an index. Every command exits non-zero with a one-line reason on
bad input (``_fail``).
"""

from __future__ import annotations

import typer

app = typer.Typer(
    name="bayes-ccr",
    help="Bayesian uncertainty quantification for CCR model predictive control.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
data_app = typer.Typer(help="Inspect and validate datasets.", no_args_is_help=True)
app.add_typer(data_app, name="data")


def fail(message: str) -> None:
    """Print a one-line reason to stderr and exit with status 2."""
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(code=2)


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
