"""Hostile-input probe of the command line (issue 17, parts 3 and 5).

Every case feeds one subcommand (or a ``--config`` file) something a careless
or hostile user would, and requires what the CLI promises for bad input: exit
status 2, exactly one line ``error: ...`` naming what is wrong in the command
line's own words (``--drop-invalid``, not ``drop_invalid=True``), no
traceback, and nothing written: the folder the case runs in is the same file
for file afterwards. Cases run the CLI in-process and fail before any
expensive work (fitting, planning), which keeps the probe fast; the few
positive checks beside them show that the same inputs, written correctly,
pass.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest

from bayes_ccr.cli import app
from tests.cli_helpers import CONTROL, INPUTS, TARGET, fit_plant_model, runner, simulate
from tests.conftest import SHARED_DATA
from tests.weather_frames import user_weather_frame

# --- fixtures: one small simulated data file and one saved model per session --


@pytest.fixture(scope="session")
def plant_csv(tmp_path_factory) -> Path:
    """Three days of the emulator's 15-minute data (288 rows)."""
    return simulate(tmp_path_factory.mktemp("probe_data") / "data.csv", "3", "01-10")


@pytest.fixture(scope="session")
def model_dir(plant_csv, tmp_path_factory) -> Path:
    """A poly-expert dynamic model on the plant's columns, saved by `fit`."""
    return fit_plant_model(plant_csv, tmp_path_factory.mktemp("probe_model") / "model")


@dataclass
class Env:
    """What a case builder gets: its own folder and the session's files."""

    tmp: Path
    plant_csv: Path
    model_dir: Path

    def model_copy(self) -> Path:
        dst = self.tmp / "model"
        shutil.copytree(self.model_dir, dst)
        return dst

    def write(self, name: str, text: str) -> Path:
        p = self.tmp / name
        p.write_text(text)
        return p


def _snapshot(root: Path) -> dict[str, tuple[int, int, int]]:
    """Every file and folder under ``root`` with its size, mtime and mode."""
    out = {}
    for p in sorted(root.rglob("*")):
        st = p.stat()
        out[str(p.relative_to(root))] = (st.st_size, st.st_mtime_ns, st.st_mode)
    return out


def _assert_one_line_error(res: Any, needles: tuple[str, ...]) -> str:
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert res.exit_code == 2, res.output
    assert len(lines) == 1, res.output
    line = lines[0]
    assert line.startswith("error: "), line
    assert "Traceback" not in res.output
    for api in ("drop_invalid", "time_column", "date_format", "base_year"):
        assert api not in line, line
    for needle in needles:
        assert needle in line, f"{needle!r} not in {line!r}"
    return line


# --- tiny files ----------------------------------------------------------------


def eplus_text(n_days: int = 60, order: list[int] | None = None) -> str:
    """An EnergyPlus-style daily file (`` MM/DD``, no year) of ``n_days`` rows."""
    days = pd.date_range("2001-01-01", periods=n_days, freq="D")
    rng = np.random.default_rng(0)
    t_out = 5 + 5 * np.sin(np.arange(n_days) / 9) + rng.normal(0, 0.5, n_days)
    t_in = 19 + 0.2 * t_out + rng.normal(0, 0.3, n_days)
    rows = [
        f" {d:%m/%d},{a:.3f},{b:.3f}" for d, a, b in zip(days, t_out, t_in, strict=True)
    ]
    if order is not None:
        rows = [rows[i] for i in order]
    header = (
        "Date/Time,Environment:Site Outdoor Air Drybulb Temperature [C](Daily),"
        "BOX:Zone Mean Air Temperature [C](Daily) "
    )
    return header + "\n" + "\n".join(rows) + "\n"


def timed_text(times: list[str], sep: str = ",") -> str:
    """A generic table: time, one input, a varying target."""
    lines = [sep.join(["time", "outdoor [C]", "room [C]"])]
    for i, t in enumerate(times):
        lines.append(sep.join([t, f"{i % 7:.1f}", f"{20 + (i % 5) * 0.3:.2f}"]))
    return "\n".join(lines) + "\n"


def hourly(n: int = 48, start: str = "2021-01-01") -> list[str]:
    return [f"{t:%Y-%m-%d %H:%M}" for t in pd.date_range(start, periods=n, freq="h")]


def weather_frame(n_hours: int = 24 * 5) -> pd.DataFrame:
    return user_weather_frame(n_hours, extra={"temp_ground [C]": 9.0})


def weather_csv(env: Env, edit: Callable[[pd.DataFrame], pd.DataFrame]) -> Path:
    p = env.tmp / "wx.csv"
    edit(weather_frame()).to_csv(p, index=False)
    return p


def retag_dynamic(model: Path, edit: Callable[[dict[str, Any]], None]) -> None:
    """Edit dynamic.json's meta and recompute its own digest (a forger's edit)."""
    from bayes_ccr.control.model import _digest

    path = model / "dynamic.json"
    doc = json.loads(path.read_text())
    edit(doc["meta"])
    doc["meta_sha256"] = _digest(doc["meta"])
    path.write_text(json.dumps(doc))


def edit_json(path: Path, edit: Callable[[Any], Any]) -> None:
    path.write_text(json.dumps(edit(json.loads(path.read_text()))))


def _reverse_inputs(doc: dict[str, Any]) -> dict[str, Any]:
    doc["meta"]["spec"]["exogenous"].reverse()
    return doc


def _rename_target(doc: dict[str, Any]) -> dict[str, Any]:
    doc["meta"]["spec"]["target"] = "ambient_temperature [C]"
    return doc


def _plant_rows(env: Env, every: int = 1, drop: int | None = None) -> Path:
    frame = pd.read_csv(env.plant_csv)
    frame = frame.iloc[::every]
    if drop is not None:
        frame = frame.drop(frame.index[drop])
    p = env.tmp / "rows.csv"
    frame.to_csv(p, index=False)
    return p


def _cal(env: Env, data: Path, model: Path | None = None) -> list[str]:
    m = model if model is not None else env.model_dir
    return ["calibrate", "--model", str(m), "--data", str(data), "--out", "cal"]


def _ctl(model: Path, *extra: str) -> list[str]:
    return ["control", "--model", str(model), "--out", "plan", *extra]


def _run_dir(env: Env, results: Any, traj: str | None = None) -> Path:
    run = env.tmp / "run"
    run.mkdir()
    (run / "results.json").write_text(json.dumps(results))
    (run / "trajectories.csv").write_text(
        traj
        if traj is not None
        else "time,room_temperature,power\n2021-01-15T00:00:00,20.1,0.5\n"
        "2021-01-15T00:15:00,20.2,0.4\n"
    )
    return run


def _tampered_fleet(env: Env, results: Any) -> Path:
    p = env.tmp / "fleet" / "houses" / "h0000" / "thermostat"
    p.mkdir(parents=True)
    text = results if isinstance(results, str) else json.dumps(results)
    (p / "results.json").write_text(text)
    return env.tmp / "fleet"


def _cfg(env: Env, text: str) -> str:
    return str(env.write("run.toml", text))


def _fit_args(data: Path, *extra: str) -> list[str]:
    return ["fit", str(data), "--target", "room", "--out", "m", *extra]


# --- the cases -------------------------------------------------------------------
# name -> builder(env) returning (argv, needles the one error line must contain).

Case = Callable[[Env], tuple[list[str], tuple[str, ...]]]

CASES: dict[str, Case] = {
    # EnergyPlus dates: only 12/31 -> 01/01 starts a new year.
    "eplus_swapped_rows": lambda e: (
        [
            "data",
            "inspect",
            str(e.write("e.csv", eplus_text(order=[*range(9), 10, 9, *range(11, 60)]))),
        ],
        ("row 11 (line 12)", "earlier than the row before", "12/31 followed by 01/01"),
    ),
    "eplus_earlier_row_appended": lambda e: (
        ["data", "inspect", str(e.write("e.csv", eplus_text(order=[*range(60), 14])))],
        ("row 61 (line 62)", "'01/15'", "earlier than the row before"),
    ),
    "eplus_earlier_row_appended_fit": lambda e: (
        [
            "fit",
            str(e.write("e.csv", eplus_text(order=[*range(60), 14]))),
            "--target",
            "Zone Mean Air Temperature",
            "--y-lags",
            "0",
            "--out",
            "m",
        ],
        ("row 61 (line 62)", "earlier than the row before"),
    ),
    "eplus_duplicated_day": lambda e: (
        [
            "data",
            "inspect",
            str(e.write("e.csv", eplus_text(order=[*range(20), 19, *range(20, 60)]))),
        ],
        ("row 21 (line 22)", "duplicated"),
    ),
    "eplus_missing_day": lambda e: (
        [
            "data",
            "inspect",
            str(e.write("e.csv", eplus_text(order=[*range(30), *range(31, 60)]))),
        ],
        ("row 31 (line 32)", "2d after the row before", "1d apart"),
    ),
    # Ordinary dates: day/month order is never guessed.
    "ddmm_ambiguous": lambda e: (
        [
            "data",
            "inspect",
            str(
                e.write("d.csv", timed_text([f"{i:02d}/01/2021" for i in range(1, 13)]))
            ),
        ],
        ("ambiguous", "--date-format '%d/%m/%Y'", "--date-format '%m/%d/%Y'"),
    ),
    "ddmm_order_changes": lambda e: (
        [
            "data",
            "inspect",
            str(e.write("d.csv", timed_text(["13/01/2021", "01/14/2021"]))),
        ],
        ("day/month order changes",),
    ),
    "two_digit_year": lambda e: (
        [
            "data",
            "inspect",
            str(e.write("d.csv", timed_text(["13/01/21", "14/01/21"]))),
        ],
        ("two-digit year", "--date-format"),
    ),
    "mixed_date_styles": lambda e: (
        [
            "data",
            "inspect",
            str(
                e.write("d.csv", timed_text(["2021-01-01", "02/01/2021", "2021-01-03"]))
            ),
        ],
        ("row 2 (line 3)", "another style"),
    ),
    "date_format_mismatch": lambda e: (
        [
            "data",
            "inspect",
            str(e.write("d.csv", timed_text(["2021-01-01", "2021-01-02"]))),
            "--date-format",
            "%d/%m/%Y",
        ],
        ("row 1 (line 2)", "does not match --date-format"),
    ),
    "mixed_utc_offsets": lambda e: (
        [
            "data",
            "inspect",
            str(
                e.write(
                    "d.csv", timed_text(["2021-01-01T00:00+01:00", "2021-01-01T01:00"])
                )
            ),
        ],
        ("row 2 (line 3)", "UTC offset"),
    ),
    # Time spacing.
    "gap_12h30": lambda e: (
        [
            "data",
            "inspect",
            str(
                e.write(
                    "g.csv",
                    timed_text(
                        [
                            *hourly(10),
                            "2021-01-01 21:30",
                            *hourly(5, "2021-01-01 22:30"),
                        ]
                    ),
                )
            ),
        ],
        ("row 11 (line 12)", "12h30min after the row before", "1h apart"),
    ),
    "uneven_rows": lambda e: (
        [
            "data",
            "inspect",
            str(
                e.write(
                    "g.csv",
                    timed_text(
                        [
                            "2021-01-01 00:00",
                            "2021-01-01 00:15",
                            "2021-01-01 00:31",
                            "2021-01-01 00:45",
                            "2021-01-01 01:00",
                        ]
                    ),
                )
            ),
        ],
        ("row 3 (line 4)", "16min after the row before", "15min apart"),
    ),
    "gap_in_fit": lambda e: (
        _fit_args(
            e.write("g.csv", timed_text([*hourly(30), *hourly(30, "2021-01-03")]))
        ),
        ("row 31 (line 32)", "after the row before"),
    ),
    "dropped_rows_leave_holes_for_lags": lambda e: (
        [
            "fit",
            str(
                e.write(
                    "h.csv",
                    timed_text(hourly(40)).replace(
                        "\n2021-01-01 05:00,5.0,", "\n2021-01-01 05:00,x,"
                    ),
                )
            ),
            "--target",
            "room",
            "--drop-invalid",
            "--out",
            "m",
        ],
        ("dropped rows leave gaps", "needs consecutive rows"),
    ),
    "hourly_rows_for_15min_model": lambda e: (
        _cal(e, _plant_rows(e, every=4)),
        ("fitted on 15min steps", "has 1h steps"),
    ),
    "calibrate_gap": lambda e: (
        _cal(e, _plant_rows(e, drop=100)),
        ("row 101 (line 102)", "30min after the row before"),
    ),
    # Messages in the CLI's words.
    "bad_cell_says_drop_invalid_flag": lambda e: (
        [
            "data",
            "inspect",
            str(
                e.write(
                    "b.csv",
                    timed_text(hourly(5)).replace(
                        "2021-01-01 02:00,2.0", "2021-01-01 02:00,oops"
                    ),
                )
            ),
        ],
        ("'outdoor [C]'", "row 3 (line 4)", "pass --drop-invalid"),
    ),
    "no_time_column_says_flag": lambda e: (
        ["data", "inspect", str(e.write("n.csv", "a,b\n1,2\n2,3\n"))],
        ("no time column", "--time-column NAME", "--time-column none"),
    ),
    "semicolon_separated": lambda e: (
        ["data", "inspect", str(e.write("s.csv", timed_text(hourly(5), sep=";")))],
        ("separated by semicolons",),
    ),
    "tab_separated": lambda e: (
        ["data", "inspect", str(e.write("t.csv", timed_text(hourly(5), sep="\t")))],
        ("separated by tabs",),
    ),
    "inspect_missing_target": lambda e: (
        [
            "data",
            "inspect",
            str(e.write("d.csv", timed_text(hourly(5)))),
            "--target",
            "nope",
        ],
        ("target column 'nope' not found",),
    ),
    # fit options.
    "fit_expert": lambda e: (
        _fit_args(e.plant_csv, "--expert", "magic"),
        ("--expert must be one of",),
    ),
    "fit_gate": lambda e: (
        _fit_args(e.plant_csv, "--gate", "magic"),
        ("--gate must be one of",),
    ),
    "fit_clusters_0": lambda e: (
        _fit_args(e.plant_csv, "--clusters", "0"),
        ("--clusters must be an integer >= 1",),
    ),
    "fit_negative_lags": lambda e: (
        _fit_args(e.plant_csv, "--y-lags", "-1"),
        ("--y-lags must be an integer >= 0",),
    ),
    "fit_out_is_a_file": lambda e: (
        [
            "fit",
            str(e.plant_csv),
            "--target",
            TARGET,
            "--out",
            str(e.write("m", "keep me")),
        ],
        ("exists and is not a directory",),
    ),
    "fit_out_read_only": lambda e: (
        [
            "fit",
            str(e.plant_csv),
            "--target",
            TARGET,
            "--out",
            str(_read_only(e) / "m"),
        ],
        ("read-only",),
    ),
    "usage_error_one_line": lambda e: (
        ["control", "--horizon", "x", "--out", "p"],
        ("'--horizon'", "bayes-ccr control --help"),
    ),
    "unknown_option_one_line": lambda e: (
        ["fit", "--horizn", "3"],
        ("No such option: --horizn",),
    ),
    # Saved models.
    "npz_truncated": lambda e: (
        _ctl(_npz(e, lambda b: b[: len(b) // 2])),
        ("arrays.npz", "not an npz archive"),
    ),
    "npz_empty": lambda e: (_ctl(_npz(e, lambda b: b"")), ("arrays.npz is empty",)),
    "npz_is_npy": lambda e: (_ctl(_npy(e)), ("not an npz archive",)),
    "dynamic_json_list": lambda e: (
        _ctl(_dyn(e, lambda d: [d])),
        ("holds a JSON list",),
    ),
    "dynamic_json_not_json": lambda e: (
        _ctl(_dyn_text(e, "{not json")),
        ("dynamic.json: not valid JSON",),
    ),
    "dynamic_json_reversed_inputs": lambda e: (
        _ctl(_dyn(e, _reverse_inputs)),
        ("modified after saving",),
    ),
    "dynamic_json_renamed_target": lambda e: (
        _cal(e, e.plant_csv, _dyn(e, _rename_target)),
        ("modified after saving",),
    ),
    "dynamic_json_other_model": lambda e: (
        _ctl(_retagged(e, lambda m: m.update(estimator_sha256="0" * 64))),
        ("belongs to another model",),
    ),
    "dynamic_json_version_99": lambda e: (
        _ctl(_dyn(e, lambda d: {**d, "format_version": 99})),
        ("format version 99",),
    ),
    "model_json_tampered": lambda e: (
        _ctl(_model_json(e)),
        ("model.json was modified after saving",),
    ),
    "model_step_vs_weather": lambda e: (
        _ctl(_retagged(e, lambda m: m.update(step_seconds=3600.0))),
        ("fitted on 1h steps", "15min steps"),
    ),
    "calibrate_bad_fraction": lambda e: (
        [
            *_cal(e, e.plant_csv),
            "--recalibrate",
            "conformal",
            "--calibration-fraction",
            "1.5",
        ],
        ("--calibration-fraction must lie in (0, 1)",),
    ),
    "calibrate_bad_method": lambda e: (
        [*_cal(e, e.plant_csv), "--recalibrate", "magic"],
        ("--recalibrate must be one of",),
    ),
    # Weather CSV.
    "weather_59_missing_days": lambda e: (
        _sim_wx(
            weather_csv(
                e, lambda f: pd.concat([f.iloc[:24], _shift(f.iloc[24:], days=59)])
            )
        ),
        ("column 'time', row 25 (line 26)", "59d1h after the row before", "at most 3h"),
    ),
    "weather_kelvin": lambda e: (
        _sim_wx(
            weather_csv(
                e, lambda f: f.assign(**{"temp_air [C]": f["temp_air [C]"] + 273.15})
            )
        ),
        ("column 'temp_air', row 1 (line 2)", "kelvin"),
    ),
    "weather_humidity_150": lambda e: (
        _sim_wx(weather_csv(e, lambda f: f.assign(**{"relative_humidity [%]": 150.0}))),
        ("column 'relative_humidity'", "plausible range"),
    ),
    "weather_nan_cell": lambda e: (
        _sim_wx(
            weather_csv(
                e,
                lambda f: f.assign(
                    **{"ghi [W/m2]": f["ghi [W/m2]"].where(f.index != 7)}
                ),
            )
        ),
        ("column 'ghi', row 8 (line 9)", "not a finite number"),
    ),
    "weather_ambiguous_dates": lambda e: (
        _sim_wx(
            weather_csv(
                e,
                lambda f: f.assign(
                    time=pd.to_datetime(f["time"]).dt.strftime("%d/%m/%Y %H:%M")
                ),
            )
        ),
        ("column 'time'", "ambiguous"),
    ),
    "weather_semicolons": lambda e: (
        _sim_wx(_semicolon_weather(e)),
        ("separated by semicolons",),
    ),
    "weather_unknown_source": lambda e: (
        ["closed-loop", "--controller", "pi", "--weather", "atlantis", "--out", "r"],
        ("unknown weather source 'atlantis'",),
    ),
    # --config: applies fully or is refused naming the key.
    "config_only_other_table": lambda e: (
        ["closed-loop", "--config", _cfg(e, "[fit]\nexpert = 'poly'\n"), "--out", "r"],
        ("nothing for bayes-ccr closed-loop", "[fit]"),
    ),
    "config_top_level_applies_with_table": lambda e: (
        [
            "control",
            "--config",
            _cfg(e, "horizon = 0\n[control]\nmembers = 10\n"),
            "--out",
            "p",
        ],
        ("--horizon must be an integer >= 1, got 0",),
    ),
    "config_nested_table": lambda e: (
        [
            "closed-loop",
            "--config",
            _cfg(e, "[closed-loop.settings]\nmembers = 3\n"),
            "--out",
            "r",
        ],
        ("[closed-loop.settings] is a table",),
    ),
    "config_seed_true": lambda e: (
        ["closed-loop", "--config", _cfg(e, "seed = true\n"), "--out", "r"],
        ("seed = True must be an integer",),
    ),
    "config_float_for_int": lambda e: (
        ["control", "--config", _cfg(e, "[control]\nhorizon = 1.5\n"), "--out", "p"],
        ("horizon = 1.5 must be an integer",),
    ),
    "config_string_for_number": lambda e: (
        ["closed-loop", "--config", _cfg(e, "days = '2'\n"), "--out", "r"],
        ("days = '2' must be a number",),
    ),
    "config_flag_name_input_applies": lambda e: (
        [
            "fit",
            str(e.plant_csv),
            "--config",
            _cfg(e, f"input = ['nope']\ncontrol = '{CONTROL}'\ntarget = '{TARGET}'\n"),
            "--out",
            "m",
        ],
        ("input column 'nope' not found",),
    ),
    "config_flag_and_param_name": lambda e: (
        [
            "fit",
            str(e.plant_csv),
            "--config",
            _cfg(e, "input = ['a']\ninputs = ['b']\n"),
            "--target",
            TARGET,
            "--out",
            "m",
        ],
        ("input and inputs both set --input",),
    ),
    "config_unknown_key": lambda e: (
        [
            "closed-loop",
            "--config",
            _cfg(e, "[closed-loop]\nmembrs = 3\n"),
            "--out",
            "r",
        ],
        ("unknown option(s) membrs",),
    ),
    "config_unknown_table": lambda e: (
        [
            "closed-loop",
            "--config",
            _cfg(e, "[closedloop]\nmembers = 3\n"),
            "--out",
            "r",
        ],
        ("[closedloop] is not a bayes-ccr command",),
    ),
    "config_key_twice": lambda e: (
        [
            "closed-loop",
            "--config",
            _cfg(e, "seed = 1\n[closed-loop]\nseed = 2\n"),
            "--out",
            "r",
        ],
        ("seed set both at the top level and in [closed-loop]",),
    ),
    "config_not_toml": lambda e: (
        ["forecast", "--config", _cfg(e, "horizon = = 3\n"), "--out", "f.csv"],
        ("cannot read",),
    ),
    "config_names_config": lambda e: (
        ["demo", "--config", _cfg(e, "config = 'other.toml'\n"), "--out", "d"],
        ("unknown option(s) config",),
    ),
    "config_fleet_bad_value": lambda e: (
        [
            "fleet",
            "--houses",
            "1",
            "--config",
            _cfg(e, "[fleet]\nresume = 'yes'\n"),
            "--out",
            "f",
        ],
        ("resume = 'yes' must be true or false",),
    ),
    # --start: MM-DD, nothing else.
    "start_with_year_and_time": lambda e: (
        ["closed-loop", "--controller", "pi", "--start", "1-15-2030", "--out", "r"],
        ("--start must be MM-DD", "'1-15-2030'"),
    ),
    "start_month_only": lambda e: (
        ["control", "--start", "12", "--out", "p"],
        ("--start must be MM-DD", "'12'"),
    ),
    "start_empty": lambda e: (
        ["forecast", "--start", "", "--out", "f.csv"],
        ("--start must be MM-DD", "''"),
    ),
    "start_feb_29": lambda e: (
        ["fleet", "--houses", "1", "--start", "02-29", "--out", "f"],
        ("no 02-29",),
    ),
    "start_iso_date_simulate": lambda e: (
        ["simulate", "--start", "2021-01-15", "--out", "d.csv"],
        ("--start must be MM-DD",),
    ),
    # closed-loop: every option before the run.
    "closed_loop_out_is_a_file": lambda e: (
        [
            "closed-loop",
            "--controller",
            "pi",
            "--days",
            "0.25",
            "--out",
            str(e.write("r", "keep")),
        ],
        ("exists and is not a directory",),
    ),
    "closed_loop_members_1": lambda e: (
        ["closed-loop", "--members", "1", "--out", "r"],
        ("--members must be an integer >= 2, got 1",),
    ),
    "closed_loop_blocking_0": lambda e: (
        ["closed-loop", "--blocking", "0", "--out", "r"],
        ("--blocking must be an integer >= 1, got 0",),
    ),
    "closed_loop_blocking_not_dividing": lambda e: (
        ["closed-loop", "--blocking", "5", "--out", "r"],
        ("--blocking 5 does not divide the --horizon 96",),
    ),
    "closed_loop_days_too_short_for_ccr": lambda e: (
        [
            "closed-loop",
            "--controller",
            "ccr-ies",
            "--days",
            "0.05",
            "--model",
            str(e.model_dir),
            "--out",
            "r",
        ],
        ("gives 5 steps", "fallback thermostat"),
    ),
    "closed_loop_days_inf": lambda e: (
        ["closed-loop", "--days", "inf", "--out", "r"],
        ("--days must be a positive finite number",),
    ),
    "closed_loop_days_nan": lambda e: (
        ["closed-loop", "--days", "nan", "--out", "r"],
        ("--days must be a positive finite number",),
    ),
    "closed_loop_days_below_a_step": lambda e: (
        ["closed-loop", "--controller", "pi", "--days", "0.001", "--out", "r"],
        ("shorter than one",),
    ),
    "closed_loop_horizon_0": lambda e: (
        ["closed-loop", "--horizon", "0", "--out", "r"],
        ("--horizon must be an integer >= 1, got 0",),
    ),
    "closed_loop_horizon_negative": lambda e: (
        ["closed-loop", "--horizon", "-4", "--out", "r"],
        ("--horizon must be an integer >= 1, got -4",),
    ),
    "closed_loop_max_iter_0": lambda e: (
        ["closed-loop", "--max-iter", "0", "--out", "r"],
        ("--max-iter must be",),
    ),
    "closed_loop_draws_0": lambda e: (
        ["closed-loop", "--controller", "ccr-nuts", "--draws", "0", "--out", "r"],
        ("--draws must be",),
    ),
    "closed_loop_forecast": lambda e: (
        ["closed-loop", "--forecast", "crystal-ball", "--out", "r"],
        ("--forecast must be one of",),
    ),
    "closed_loop_expert": lambda e: (
        ["closed-loop", "--expert", "magic", "--out", "r"],
        ("--expert must be one of",),
    ),
    "closed_loop_heat_pump": lambda e: (
        ["closed-loop", "--heat-pump", "magic", "--out", "r"],
        ("--heat-pump must be gshp or ashp",),
    ),
    "closed_loop_train_days": lambda e: (
        ["closed-loop", "--train-days", "-1", "--out", "r"],
        ("--train-days must be a positive finite",),
    ),
    "closed_loop_window_outside_year": lambda e: (
        [
            "closed-loop",
            "--controller",
            "pi",
            "--start",
            "12-30",
            "--days",
            "5",
            "--out",
            "r",
        ],
        ("outside the weather year",),
    ),
    "closed_loop_model_not_a_model": lambda e: (
        ["closed-loop", "--model", str(e.tmp), "--out", "r"],
        ("no dynamic.json",),
    ),
    # control.
    "control_horizon_0": lambda e: (
        ["control", "--horizon", "0", "--out", "p"],
        ("--horizon must be an integer >= 1, got 0",),
    ),
    "control_horizon_negative": lambda e: (
        ["control", "--horizon", "-1", "--out", "p"],
        ("--horizon must be an integer >= 1, got -1",),
    ),
    "control_out_is_a_file": lambda e: (
        ["control", "--out", str(e.write("p", "keep"))],
        ("exists and is not a directory",),
    ),
    "control_out_read_only": lambda e: (
        ["control", "--out", str(_read_only(e) / "p")],
        ("read-only",),
    ),
    "control_chains_0": lambda e: (
        ["control", "--method", "nuts", "--chains", "0", "--out", "p"],
        ("--chains must be",),
    ),
    "control_hour_24": lambda e: (
        ["control", "--hour", "24", "--out", "p"],
        ("--hour must lie in [0, 24)",),
    ),
    "control_hour_nan": lambda e: (
        ["control", "--hour", "nan", "--out", "p"],
        ("--hour must lie in [0, 24)",),
    ),
    "control_horizon_past_weather": lambda e: (
        _ctl(e.model_dir, "--start", "12-31", "--hour", "20"),
        ("runs past the weather",),
    ),
    # fleet.
    "fleet_out_is_a_file": lambda e: (
        ["fleet", "--houses", "1", "--out", str(e.write("f", "keep"))],
        ("exists and is not a directory",),
    ),
    "fleet_resume_tampered_run_info": lambda e: (
        [
            "fleet",
            "--houses",
            "1",
            "--scheduler",
            "none",
            "--out",
            str(_tampered_fleet(e, {"run_info": "x"})),
        ],
        ("is not a result a fleet run wrote", "--no-resume"),
    ),
    "fleet_resume_tampered_metric": lambda e: (
        [
            "fleet",
            "--houses",
            "1",
            "--scheduler",
            "none",
            "--out",
            str(
                _tampered_fleet(e, {"run_info": {"task": {}}, "discomfort_kh": "lots"})
            ),
        ],
        ("discomfort_kh is 'lots'",),
    ),
    "fleet_resume_not_json": lambda e: (
        [
            "fleet",
            "--houses",
            "1",
            "--scheduler",
            "none",
            "--out",
            str(_tampered_fleet(e, "{cut")),
        ],
        ("results.json: not valid JSON", "--no-resume"),
    ),
    "fleet_workers_0": lambda e: (
        ["fleet", "--houses", "1", "--workers", "0", "--out", "f"],
        ("--workers must be",),
    ),
    "fleet_houses_0": lambda e: (
        ["fleet", "--houses", "0", "--out", "f"],
        ("--houses must be a positive",),
    ),
    "fleet_days_inf": lambda e: (
        ["fleet", "--houses", "1", "--days", "inf", "--out", "f"],
        ("--days must be a positive finite",),
    ),
    # report.
    "report_empty_results_list": lambda e: (
        ["report", str(_run_dir(e, [])), "--out", "rep"],
        ("holds a JSON list",),
    ),
    "report_empty_results_object": lambda e: (
        ["report", str(_run_dir(e, {})), "--out", "rep"],
        ("holds an empty object",),
    ),
    "report_kpi_not_a_number": lambda e: (
        [
            "report",
            str(_run_dir(e, {"controller": "pi", "discomfort_kh": "low"})),
            "--out",
            "rep",
        ],
        ("discomfort_kh is 'low'",),
    ),
    "report_malformed_trajectories": lambda e: (
        [
            "report",
            str(_run_dir(e, {"controller": "pi"}, 'a,"b\n1,2\n')),
            "--out",
            "rep",
        ],
        ("trajectories.csv",),
    ),
    "report_trajectories_missing_column": lambda e: (
        [
            "report",
            str(_run_dir(e, {"controller": "pi"}, "time,power\n2021-01-01T00:00,1\n")),
            "--out",
            "rep",
        ],
        ("no column(s) room_temperature",),
    ),
    "report_trajectories_bad_number": lambda e: (
        [
            "report",
            str(
                _run_dir(
                    e,
                    {"controller": "pi"},
                    "time,room_temperature,power\n2021-01-01T00:00,warm,1\n",
                )
            ),
            "--out",
            "rep",
        ],
        ("column 'room_temperature', row 1", "'warm' is not a number"),
    ),
    "report_out_is_a_file": lambda e: (
        [
            "report",
            str(_run_dir(e, {"controller": "pi"})),
            "--out",
            str(e.write("rep", "keep")),
        ],
        ("exists and is not a directory",),
    ),
    # forecast, simulate, demo.
    "forecast_out_is_a_dir": lambda e: (
        ["forecast", "--out", str(e.tmp)],
        ("is a directory",),
    ),
    "forecast_out_suffix": lambda e: (
        ["forecast", "--out", "f.txt"],
        ("--out must end in .csv",),
    ),
    "forecast_horizon_0": lambda e: (
        ["forecast", "--horizon", "0", "--out", "f.csv"],
        ("--horizon must be an integer >= 1",),
    ),
    "forecast_unknown_variable": lambda e: (
        ["forecast", "--variable", "snow", "--out", "f.csv"],
        ("--variable snow not in the weather",),
    ),
    "forecast_train_days_inf": lambda e: (
        ["forecast", "--train-days", "inf", "--out", "f.csv"],
        ("--train-days must be a positive finite",),
    ),
    "simulate_out_suffix": lambda e: (
        ["simulate", "--out", "d.txt"],
        ("--out must end in .csv or .parquet",),
    ),
    "simulate_days_inf": lambda e: (
        ["simulate", "--days", "inf", "--out", "d.csv"],
        ("--days must be a positive finite",),
    ),
    "simulate_step": lambda e: (
        ["simulate", "--step", "7min", "--days", "1", "--out", "d.csv"],
        ("divide one hour",),
    ),
    "demo_members_1": lambda e: (
        ["demo", "--members", "1", "--out", "d"],
        ("--members must be an integer >= 2",),
    ),
    "demo_horizon_0": lambda e: (
        ["demo", "--horizon", "0", "--out", "d"],
        ("--horizon must be an integer >= 1",),
    ),
    "demo_stop_rhat_below_1": lambda e: (
        ["demo", "--stop-rhat", "0.99", "--out", "d"],
        ("--stop-rhat must be 0 (off) or in (1, 2)",),
    ),
    "closed_loop_seed_negative": lambda e: (
        ["closed-loop", "--seed", "-1", "--out", "r"],
        ("--seed must be an integer >= 0",),
    ),
    "simulate_seed_negative": lambda e: (
        ["simulate", "--seed", "-3", "--out", "d.csv"],
        ("--seed must be an integer >= 0",),
    ),
    "demo_out_is_a_file": lambda e: (
        ["demo", "--out", str(e.write("d", "keep"))],
        ("exists and is not a directory",),
    ),
}


def _read_only(env: Env) -> Path:
    ro = env.tmp / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    return ro


def _npz(env: Env, edit: Callable[[bytes], bytes]) -> Path:
    m = env.model_copy()
    p = m / "arrays.npz"
    p.write_bytes(edit(p.read_bytes()))
    return m


def _npy(env: Env) -> Path:
    m = env.model_copy()
    with (m / "arrays.npz").open("wb") as f:
        np.save(f, np.arange(5.0))
    return m


def _dyn(env: Env, edit: Callable[[Any], Any]) -> Path:
    m = env.model_copy()
    edit_json(m / "dynamic.json", edit)
    return m


def _dyn_text(env: Env, text: str) -> Path:
    m = env.model_copy()
    (m / "dynamic.json").write_text(text)
    return m


def _retagged(env: Env, edit: Callable[[dict[str, Any]], None]) -> Path:
    m = env.model_copy()
    retag_dynamic(m, edit)
    return m


def _model_json(env: Env) -> Path:
    m = env.model_copy()

    def edit(doc: dict[str, Any]) -> dict[str, Any]:
        doc["meta"]["n_clusters"] = 1
        return doc

    edit_json(m / "model.json", edit)
    return m


def _shift(frame: pd.DataFrame, days: int) -> pd.DataFrame:
    t = pd.to_datetime(frame["time"]) + pd.Timedelta(days=days)
    return frame.assign(time=t.dt.strftime("%Y-%m-%d %H:%M"))


def _semicolon_weather(env: Env) -> Path:
    p = env.tmp / "wx.csv"
    weather_frame().to_csv(p, index=False, sep=";")
    return p


def _sim_wx(path: Path) -> list[str]:
    return ["simulate", "--weather", str(path), "--days", "1", "--out", "d.csv"]


@pytest.mark.parametrize("name", sorted(CASES))
def test_hostile_input_is_one_line_and_writes_nothing(
    name, tmp_path, monkeypatch, plant_csv, model_dir
):
    work = tmp_path / "work"
    work.mkdir()
    env = Env(tmp=work, plant_csv=plant_csv, model_dir=model_dir)
    args, needles = CASES[name](env)
    monkeypatch.chdir(work)
    before = _snapshot(tmp_path)
    res = runner.invoke(app, args)
    try:
        _assert_one_line_error(res, needles)
        assert _snapshot(tmp_path) == before, "the failed command left files behind"
    finally:
        for p in work.rglob("*"):
            if p.is_dir():
                p.chmod(0o755)


def test_probe_covers_every_subcommand_and_config(tmp_path, plant_csv, model_dir):
    seen, configs = set(), 0
    for i, build in enumerate(CASES.values()):
        work = tmp_path / str(i)
        work.mkdir()
        args, _ = build(Env(tmp=work, plant_csv=plant_csv, model_dir=model_dir))
        seen.add(args[0])
        configs += "--config" in args
        for p in work.rglob("*"):
            if p.is_dir():
                p.chmod(0o755)
    from typer.main import get_command

    assert seen == set(get_command(app).commands)  # type: ignore[attr-defined]
    assert len(CASES) >= 60
    assert configs >= 10


# --- positive checks: the same inputs, written correctly, pass ----------------------


def test_paper_files_load_with_two_explicit_years():
    from bayes_ccr.data import load_csv

    for name, target in (
        ("GSHP.csv", "Zone Mean Air Temperature"),
        ("Box.csv", "Zone Mean Air Temperature"),
    ):
        path = SHARED_DATA / name
        if not path.exists():
            pytest.skip(f"{path} not present")
        ds = load_csv(path, target=target)
        assert len(ds) == 730
        assert ds.time[0] == pd.Timestamp("2001-01-01")
        assert ds.time[365] == pd.Timestamp("2002-01-01")
        assert ds.time[-1] == pd.Timestamp("2002-12-31")
        assert ds.step == pd.Timedelta("1D")


@pytest.mark.parametrize(
    ("edit", "needle"),
    [
        (
            lambda rows: [*rows[:100], rows[101], rows[100], *rows[102:]],
            "row 102 (line 103)",
        ),
        (lambda rows: [*rows, rows[40]], "row 731 (line 732)"),
        (lambda rows: [*rows[:200], rows[199], *rows[200:]], "duplicated"),
    ],
)
def test_planted_errors_in_the_paper_file(tmp_path, edit, needle):
    path = SHARED_DATA / "GSHP.csv"
    if not path.exists():
        pytest.skip(f"{path} not present")
    header, *rows = path.read_text().splitlines()
    bad = tmp_path / "GSHP.csv"
    bad.write_text("\n".join([header, *edit(rows)]) + "\n")
    res = runner.invoke(app, ["data", "inspect", str(bad)])
    _assert_one_line_error(res, (needle,))


def test_date_format_settles_day_month(tmp_path):
    p = tmp_path / "d.csv"
    p.write_text(timed_text([f"{i:02d}/01/2021" for i in range(1, 13)]))
    res = runner.invoke(
        app, ["data", "inspect", str(p), "--date-format", "%d/%m/%Y", "--json"]
    )
    assert res.exit_code == 0, res.output
    info = json.loads(res.output)
    assert info["time_start"] == "2021-01-01 00:00:00"
    assert info["time_end"] == "2021-01-12 00:00:00"
    assert info["step"] == "1 days 00:00:00"
    # A day above 12 settles the order without a format.
    p.write_text(timed_text([f"{i:02d}/01/2021" for i in range(5, 15)]))
    res = runner.invoke(app, ["data", "inspect", str(p), "--json"])
    assert res.exit_code == 0, res.output
    assert json.loads(res.output)["time_end"] == "2021-01-14 00:00:00"


def test_wide_file_inspects(tmp_path):
    """20,000 columns: the role checks are linear (quadratic took 19 s here)."""
    n_cols, n_rows = 20_000, 5
    rng = np.random.default_rng(0)
    values = rng.normal(size=(n_rows, n_cols))
    lines = ["time," + ",".join(f"c{j}" for j in range(n_cols))]
    lines += [
        t + "," + ",".join(f"{v:.3f}" for v in row)
        for t, row in zip(hourly(n_rows), values, strict=True)
    ]
    p = tmp_path / "wide.csv"
    p.write_text("\n".join(lines) + "\n")
    res = runner.invoke(app, ["data", "inspect", str(p), "--json"])
    assert res.exit_code == 0, res.output
    info = json.loads(res.output)
    assert len(info["columns"]) == n_cols
    assert info["columns"][-1]["role"] == "target"
    res = runner.invoke(app, ["data", "inspect", str(p)])
    assert res.exit_code == 0, res.output
    assert "more inputs not shown; --json lists every column" in res.output
    assert f"{n_cols - 1} inputs, 0 controls" in res.output


def test_model_records_its_step_and_old_files_still_load(
    model_dir, plant_csv, tmp_path
):
    from bayes_ccr.control.model import DynamicModel

    model = DynamicModel.load(model_dir)
    assert model.step_ == pd.Timedelta("15min")
    doc = json.loads((model_dir / "dynamic.json").read_text())
    assert doc["format_version"] == 2
    assert doc["meta"]["step_seconds"] == 900.0
    # A version-1 file (spec only) loads; its step is unknown and not checked.
    old = tmp_path / "old"
    shutil.copytree(model_dir, old)
    (old / "dynamic.json").write_text(
        json.dumps({"format_version": 1, "spec": doc["meta"]["spec"]})
    )
    assert DynamicModel.load(old).step_ is None
    hourly_rows = tmp_path / "hourly.csv"
    pd.read_csv(plant_csv).iloc[::4].to_csv(hourly_rows, index=False)
    res = runner.invoke(
        app,
        [
            "calibrate",
            "--model",
            str(old),
            "--data",
            str(hourly_rows),
            "--out",
            str(tmp_path / "cal"),
        ],
    )
    assert res.exit_code == 0, res.output
    assert (tmp_path / "cal" / "calibration.json").exists()
    assert not list(tmp_path.glob(".*.tmp"))


def test_config_applies_top_level_and_table_and_flag_names(tmp_path, plant_csv):
    cfg = tmp_path / "fit.toml"
    cfg.write_text(
        f"target = '{TARGET}'\nexpert = 'poly'\n"
        f"[fit]\ninput = {list(INPUTS)!r}\ncontrol = '{CONTROL}'\nclusters = 2\n"
        "[closed-loop]\nhorizon = 16\n"
    )
    out = tmp_path / "m"
    res = runner.invoke(
        app, ["fit", str(plant_csv), "--config", str(cfg), "--out", str(out)]
    )
    assert res.exit_code == 0, res.output
    assert "fitted poly experts" in res.output
    assert "2 clusters" in res.output
    spec = json.loads((out / "dynamic.json").read_text())["meta"]["spec"]
    assert spec["exogenous"] == list(INPUTS)
    assert spec["controls"] == [CONTROL]


def test_expert_and_gate_names_match_the_registries():
    from bayes_ccr.ccr.experts import EXPERTS
    from bayes_ccr.ccr.gates import GATES
    from bayes_ccr.commands.fit import EXPERT_NAMES, GATE_NAMES

    assert set(EXPERT_NAMES) == set(EXPERTS)
    assert set(GATE_NAMES) == set(GATES)
