"""Weather forecast skill per lead time and fit/forecast times.

``python -m benchmarks.bench_forecast``. For Greensboro and Sand Point (TMY3,
hourly), the XGBoost and LSTM forecasters and the baselines are fitted on the year minus
a held-out block (15 Oct - 15 Nov, with 2-day gaps either side) and scored
from origins every 6 h inside the block: RMSE, CRPS and 90 % coverage at 1 h,
6 h and 24 h leads for air temperature and GHI. Then the fit time at 15 min
(max_horizon 96, the control horizon) and the time of one forecast.
"""

from __future__ import annotations

import os
import time

os.environ.setdefault("OMP_NUM_THREADS", "1")

import pandas as pd
import torch

from bayes_ccr.data.weather import load_weather
from bayes_ccr.forecast import LSTMForecaster, XGBoostForecaster, forecast_skill

TEST_START, TEST_END = "2021-10-15", "2021-11-15"
GAP_START, GAP_END = "2021-10-13", "2021-11-18"
COLUMNS = ["temp_air", "ghi"]


def _split(w: pd.DataFrame) -> pd.DataFrame:
    return w[(w.index < GAP_START) | (w.index >= GAP_END)]


def skill_table(site: str) -> pd.DataFrame:
    w = load_weather(site, step="1h")
    t0 = time.perf_counter()
    f = XGBoostForecaster(max_horizon=24, seed=0).fit(_split(w), COLUMNS)
    fit_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    g = LSTMForecaster(max_horizon=24, seed=0).fit(_split(w), COLUMNS)
    fit_lstm_s = time.perf_counter() - t0
    origins = w.loc[TEST_START:TEST_END].index[::6]
    t0 = time.perf_counter()
    table = forecast_skill(f, w, origins, 24, COLUMNS, leads=[1, 6, 24])
    lstm = forecast_skill(g, w, origins, 24, COLUMNS, leads=[1, 6, 24], baselines={})
    table = pd.concat([table, lstm], ignore_index=True)
    table.insert(0, "site", site)
    print(
        f"{site}: fit (hourly, 2 variables) XGBoost {fit_s:.1f} s, LSTM "
        f"{fit_lstm_s:.1f} s; skill over {len(origins)} origins "
        f"{time.perf_counter() - t0:.1f} s"
    )
    return table


def timing_15min() -> None:
    w = load_weather("greensboro", step="15min")
    train = _split(w)
    t0 = time.perf_counter()
    f = XGBoostForecaster(max_horizon=96, seed=0).fit(train, COLUMNS)
    fit_s = time.perf_counter() - t0
    history = w.loc[:"2021-10-20 12:00"]
    f.forecast(history, 96)
    t0 = time.perf_counter()
    n = 20
    for _ in range(n):
        f.forecast(history, 96, n_samples=100, seed=0)
    fc_ms = (time.perf_counter() - t0) / n * 1e3
    print(
        f"15 min, horizon 96, 2 variables: fit {fit_s:.1f} s; one forecast "
        f"with 100 sample paths {fc_ms:.0f} ms"
    )


def main() -> None:
    torch.set_num_threads(1)
    pd.set_option("display.width", 140)
    tables = [skill_table(site) for site in ("greensboro", "sandpoint")]
    table = pd.concat(tables, ignore_index=True)
    cols = ["site", "variable", "lead_hours", "forecaster", "rmse", "crps", "coverage"]
    print(
        table[cols]
        .sort_values(["site", "variable", "lead_hours", "rmse"])
        .to_string(index=False, float_format=lambda x: f"{x:.3g}")
    )
    timing_15min()


if __name__ == "__main__":
    main()
