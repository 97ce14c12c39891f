"""The uncertainty report: files, page sections, JSON and NetCDF round trips."""

from __future__ import annotations

import html
import json
import re
from types import SimpleNamespace

import arviz as az
import numpy as np
import pandas as pd
import pytest

from bayes_ccr.ccr.predictive import GaussianPredictive
from bayes_ccr.control import ControlProblem, History, LagSpec, plan
from bayes_ccr.report import build_report, plot_pit, write_report
from bayes_ccr.report.build import FIGURE_FILES, SECTION_TITLES
from bayes_ccr.report.html import format_number
from inference.agreement import agreement
from inference.posterior import Posterior

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
LEVELS = (0.05, 0.25, 0.5, 0.75, 0.95)
H = 16


def _plan(rng: np.random.Generator) -> SimpleNamespace:
    """A Plan-like object: quantile methods and the problem attributes used."""
    controls = rng.uniform(0.0, 3.0, size=(100, H, 1))
    temps = 19.0 + np.cumsum(rng.normal(0.0, 0.1, size=(100, H)), axis=1)
    sp = np.where(np.arange(H) < H // 2, 17.5, 21.0)
    problem = SimpleNamespace(
        step_hours=0.25,
        setpoint_path=sp,
        band_path=(sp - 1.0, sp + 1.0),
        control_bounds=(np.array([0.0]), np.array([3.0])),
    )
    post = Posterior(
        draws=rng.uniform(0.0, 3.0, size=(1, 100, 4)), method="lm_ies", kind="ensemble"
    )

    def quantiles(x):
        q = np.quantile(x, LEVELS, axis=0)
        return lambda: {f"{lv:g}": q[i] for i, lv in enumerate(LEVELS)}

    return SimpleNamespace(
        posterior=post,
        problem=problem,
        control_quantiles=quantiles(controls),
        temperature_quantiles=quantiles(temps),
    )


def _fan(rng: np.random.Generator) -> dict[str, np.ndarray]:
    """A scenario fan (bayes_ccr.control.risk.scenario_fan's keys)."""
    temps = 20.0 + np.cumsum(rng.normal(0.0, 0.1, size=(8, H)), axis=1)
    return {
        "weather": rng.normal(2.0, 1.0, size=(8, H, 2)),
        "temperature": temps,
        "mean_temperature": temps.mean(axis=0),
        "lower": np.full(H, 19.5),
        "upper": np.full(H, 23.0),
        "violation": (temps < 19.5).mean(axis=0),
    }


def _trajectories(rng: np.random.Generator) -> dict[str, pd.DataFrame]:
    idx = pd.date_range("2026-01-10", periods=96, freq="15min", name="time")
    sp = np.where((idx.hour >= 7) & (idx.hour < 22), 21.0, 17.5)
    out = {}
    for name, offset in (("thermostat", 0.2), ("oracle", 0.0), ("ccr_mpc", -0.1)):
        room = sp + offset + rng.normal(0.0, 0.2, idx.size)
        df = pd.DataFrame(
            {
                "room_temperature": room,
                "measured_temperature": room + rng.normal(0.0, 0.05, idx.size),
                "power": rng.uniform(0.0, 3.0, idx.size),
                "setpoint": sp,
                "comfort_lower": sp - 1.0,
                "comfort_upper": sp + 1.0,
                "price": 0.2,
            },
            index=idx,
        )
        if name == "ccr_mpc":
            med = df["measured_temperature"].shift(-1).to_numpy()
            df["lead1_median"] = med
            for level, z in ((90, 1.645), (50, 0.674)):
                df[f"lead1_lo{level}"] = med - z * 0.1
                df[f"lead1_hi{level}"] = med + z * 0.1
        out[name] = df
    return out


KPIS = {
    "thermostat": {
        "controller": "thermostat",
        "discomfort_kh": 1.25,
        "energy_kwh": 40.5,
        "total_cost": 9.75,
        "coverage_90": None,
        "n_steps": 96,
        "discomfort_price_per_kh": 1.0,
        "config": {"seed": 7},
    },
    "ccr_mpc": {
        "controller": "ccr_mpc",
        "discomfort_kh": 0.5,
        "energy_kwh": 35.25,
        "total_cost": 8.0,
        "coverage_90": 0.875,
        "n_steps": 96,
        "n_switches": 12.0,
        "step_time_median_s": float("nan"),
    },
}
CONFIG = {"seed": 7, "days": 1, "mpc": {"horizon": H, "method": "lm_ies"}}


@pytest.fixture(scope="module")
def full_report(tmp_path_factory):
    rng = np.random.default_rng(0)
    out = tmp_path_factory.mktemp("report")
    ies = Posterior(
        draws=rng.normal(size=(1, 40, 3)),
        method="lm_ies",
        kind="ensemble",
        iterations={
            "objective": 50.0 * 0.5 ** np.arange(6),
            "data_mismatch": 5.0 * 0.6 ** np.arange(6),
            "accepted": np.array([True, True, False, True, True, True]),
        },
    )
    nuts = Posterior(
        draws=np.random.default_rng(0).normal(size=(2, 50, 3)),
        method="nuts",
        kind="mcmc",
    )
    plan = _plan(rng)
    cal_rng = np.random.default_rng(1)
    index = build_report(
        out,
        config=CONFIG,
        kpis=KPIS,
        trajectories=_trajectories(rng),
        plan=plan,
        scenario_fan=_fan(rng),
        agreement=agreement({"nuts": nuts, "lm_ies": ies}),
        applied=np.median(plan.control_quantiles()["0.5"], axis=1) + 0.1,
        realised=plan.temperature_quantiles()["0.5"] + 0.1,
        ies_posterior=ies,
        mcmc_posterior=nuts,
        calibration={
            "nominal": [0.5, 0.8, 0.9, 0.95],
            "empirical": [0.48, 0.79, 0.91, 0.94],
            "n": 400,
            "pit": cal_rng.uniform(size=400),
            "crps": 0.12,
            "interval_score": 0.8,
        },
    )
    return SimpleNamespace(out=out, index=index, nuts=nuts, ies=ies)


def test_every_figure_is_a_real_png(full_report):
    for name in FIGURE_FILES.values():
        path = full_report.out / name
        assert path.is_file(), name
        assert path.read_bytes()[:8] == PNG_MAGIC, name
        assert path.stat().st_size > 10_000, name


def test_page_has_every_section_and_its_images(full_report):
    page = full_report.index.read_text(encoding="utf-8")
    assert full_report.index == full_report.out / "index.html"
    for title in SECTION_TITLES.values():
        assert html.escape(title) in page, title
    for heading in ("Run configuration", "KPIs against the baselines"):
        assert heading in page
    srcs = re.findall(r'<img src="([^"]+)"', page)
    assert sorted(srcs) == sorted(FIGURE_FILES.values())
    for src in srcs:
        assert (full_report.out / src).is_file()
    assert "Skipped" not in page
    assert "Total cost = energy cost + 1 currency units per K·h" in page
    # self-contained: no external resources
    assert "http://" not in page
    assert "https://" not in page
    assert "<script" not in page


def test_kpi_and_config_tables(full_report):
    page = full_report.index.read_text(encoding="utf-8")
    kpi = page.split('id="kpis-against-the-baselines"')[1].split("</section>")[0]
    assert kpi.count("<tr>") == 1 + len(KPIS)  # header + one row per controller
    assert "discomfort [K·h]" in kpi
    assert ">0.8750<" in kpi
    assert ">12<" in kpi  # a count stored as float is shown as an integer
    assert ">–<" in kpi  # None and NaN are shown as missing
    cfg = page.split('id="run-configuration"')[1].split("</section>")[0]
    assert cfg.index(">seed<") < cfg.index(">days<")  # the seed comes first
    assert ">mpc.horizon<" in cfg


def test_kpis_json_round_trips(full_report):
    data = json.loads((full_report.out / "kpis.json").read_text())
    assert set(data) == set(KPIS)
    for name, row in KPIS.items():
        for key, value in row.items():
            if isinstance(value, float) and np.isnan(value):
                assert data[name][key] is None
            else:
                assert data[name][key] == value


def test_netcdf_reads_back_with_arviz(full_report):
    idata = az.from_netcdf(str(full_report.out / "posterior_mcmc.nc"))
    theta = idata.posterior["theta"].transpose("chain", "draw", "param").values
    np.testing.assert_array_equal(theta, full_report.nuts.draws)
    assert idata.attrs["method"] == "nuts"
    ies = Posterior.from_netcdf(full_report.out / "posterior_ies.nc")
    np.testing.assert_array_equal(
        ies.iterations["objective"], full_report.ies.iterations["objective"]
    )


def test_mcmc_table_matches_diagnostics(full_report):
    page = full_report.index.read_text(encoding="utf-8")
    table = page.split('id="mcmc-diagnostics-r-hat-and-ess"')[1]
    table = table.split("</section>")[0]
    assert table.count("<tr>") == 1 + 3
    rhat = full_report.nuts.diagnostics()["r_hat"]
    assert f">{format_number(float(rhat[0]))}<" in table


def test_agreement_table_and_json(full_report):
    page = full_report.index.read_text(encoding="utf-8")
    table = page.split('id="inverse-methods-beside-the-nuts-reference-table"')[1]
    table = table.split("</section>")[0]
    # header, the reference, LM-IES, and the reference's MC-noise row
    assert table.count("<tr>") == 1 + 2 + 1
    data = json.loads((full_report.out / "agreement.json").read_text())
    assert data["reference"] == "nuts"
    assert [r["method"] for r in data["rows"]] == ["nuts", "lm_ies"]
    assert data["rows"][0]["max_abs_smd"] == 0.0


def test_missing_sections_are_reported_as_skipped(tmp_path):
    index = build_report(tmp_path, config=CONFIG, kpis=KPIS, trajectories=None)
    page = index.read_text(encoding="utf-8")
    for key in ("mcmc", "mcmc_table", "ies_objective", "closed_loop", "pit"):
        assert f"Skipped: {html.escape(SECTION_TITLES[key])}" in page, key
    assert "no MCMC posterior was given" in page
    assert "<img" not in page
    assert not (tmp_path / "posterior_mcmc.nc").exists()
    assert (tmp_path / "kpis.json").is_file()


def test_write_report_escapes_text_and_checks_images(tmp_path):
    plot_pit(np.random.default_rng(2).uniform(size=100), tmp_path / "p.png")
    index = write_report(
        tmp_path,
        title="<script>alert(1)</script>",
        config={"note": "a & b"},
        kpis={"x<y": {"energy_kwh": 1.0}},
        figures=[("PIT <1>", "p.png", "caption & more")],
        tables=[("T", pd.DataFrame({"a": [1.5], "b": ["<b>"]}))],
        notes=["Skipped: nothing <really>"],
    )
    page = index.read_text(encoding="utf-8")
    assert "<script>" not in page
    assert "&lt;script&gt;" in page
    assert "a &amp; b" in page
    assert "x&lt;y" in page
    assert "&lt;b&gt;" in page
    with pytest.raises(FileNotFoundError, match=r"missing\.png"):
        write_report(
            tmp_path,
            title="t",
            config={},
            kpis={},
            figures=[("F", "missing.png", "")],
        )


@pytest.mark.parametrize(
    ("value", "text"),
    [
        (None, "–"),
        (float("nan"), "–"),
        (True, "yes"),
        (1234567, "1\u2009234\u2009567"),
        (0.0, "0"),
        (12.3456, "12.35"),
        (0.5, "0.5000"),
        (1.5e-5, "1.500e-05"),
        (np.float32(2.0), "2.000"),
        ("text", "text"),
    ],
)
def test_format_number(value, text):
    assert format_number(value) == text


class _Room:
    """y_t = y_{t-1} + 0.02 (T_out - y_{t-1}) + 0.5 u_t + 0.3 u_{t-1} + N(0, 0.1²)."""

    spec = LagSpec(
        exogenous=("t_out",), controls=("power",), target="t_room", y_lags=1, u_lags=1
    )
    supports_torch = False
    n_features_in_ = spec.n_features

    def predict_dist(self, X):
        x = np.asarray(X, dtype=float)
        m = x[:, 3] + 0.02 * (x[:, 0] - x[:, 3]) + 0.5 * x[:, 1] + 0.3 * x[:, 2]
        return GaussianPredictive(m, np.full(len(m), 0.01))

    def training_range(self):
        return np.array([-10.0, 0.0, 0.0, 12.0]), np.array([15.0, 3.0, 3.0, 25.0])


def test_report_from_a_real_plan(tmp_path):
    horizon = 16
    problem = ControlProblem(
        model=_Room(),
        forecast=np.full((horizon, 1), 3.0),
        setpoint=np.where(np.arange(horizon) < 6, 17.5, 21.0),
        bounds=(0.0, 3.0),
        horizon=horizon,
        blocking=4,
        history=History(y=np.array([19.0]), u=np.array([[0.0]])),
    )
    p = plan(problem, "lm_ies", seed=0, n_members=30, n_predictive=100)
    index = build_report(
        tmp_path,
        config={"seed": 0},
        kpis={},
        trajectories=None,
        plan=p,
        applied=p.first_control(),
        ies_posterior=p.posterior,
    )
    for key in (
        "control_bands",
        "scenario_fan",
        "temperature_intervals",
        "ies_objective",
    ):
        png = tmp_path / FIGURE_FILES[key]
        assert png.read_bytes()[:8] == PNG_MAGIC, key
    page = index.read_text(encoding="utf-8")
    assert html.escape(SECTION_TITLES["control_bands"]) in page
    back = Posterior.from_netcdf(tmp_path / "posterior_ies.nc")
    np.testing.assert_allclose(back.draws, p.posterior.draws)
