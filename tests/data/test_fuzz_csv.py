"""Random malformed CSV text: a valid Dataset or a DataError, never another exception."""

from __future__ import annotations

import math
import tempfile
from pathlib import Path

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from bayes_ccr.data import DataError, DataWarning, load_csv

cells = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers(-5, 5).map(str),
    st.sampled_from(
        ["", " ", "nan", "inf", "-inf", "x", '"', "1,2", "\x00", "é", "1e999"]
    ),
    st.text(max_size=4),
)
times = st.one_of(
    st.sampled_from(
        ["2021-01-01 00:00", "2021-01-01 01:00", " 01/01", " 02/30", "bad", ""]
    ),
    st.text(max_size=6),
)


@st.composite
def csv_text(draw):
    n_cols = draw(st.integers(1, 4))
    header = [
        "time",
        *[draw(st.sampled_from(["a", "b [C]", "y", " y", "a"])) for _ in range(n_cols)],
    ]
    if draw(st.booleans()):
        header = header[1:]
    lines = [",".join(header)]
    for _ in range(draw(st.integers(0, 6))):
        width = len(header) + draw(st.integers(-1, 1))
        row = [draw(times)] + [draw(cells) for _ in range(max(width - 1, 0))]
        lines.append(",".join(row))
    sep = draw(st.sampled_from(["\n", "\r\n"]))
    return sep.join(lines) + draw(st.sampled_from(["", sep]))


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(text=csv_text(), drop=st.booleans())
def test_malformed_csv_gives_dataset_or_data_error(text, drop):
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "f.csv"
        path.write_text(text, encoding="utf-8", errors="surrogatepass")
        try:
            import warnings

            with warnings.catch_warnings():
                warnings.simplefilter("ignore", DataWarning)
                ds = load_csv(path, target="y", drop_invalid=drop)
        except DataError as exc:
            assert str(path) in str(exc)
            return
    X, y = ds.to_numpy()
    assert np.isfinite(X).all()
    assert np.isfinite(y).all()
    assert len(ds) >= 2
    assert math.isfinite(float(y.std()))


@settings(max_examples=100, deadline=None)
@given(data=st.binary(max_size=200))
def test_random_bytes_never_crash_otherwise(data):
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "f.csv"
        path.write_bytes(data)
        try:
            ds = load_csv(path, target="y", time_column=False)
        except DataError as exc:
            assert str(path) in str(exc)
            return
    assert np.isfinite(ds.to_numpy()[1]).all()
