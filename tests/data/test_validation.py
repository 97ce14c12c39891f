"""Every DataError case names the file, the column and the first bad row."""

from __future__ import annotations

import pytest

from bayes_ccr.data import DataError, DataWarning, load_csv

GOOD = "time,a [C],b [W],y [C]\n"
ROWS = [
    "2021-01-01 00:00,1,10,20",
    "2021-01-01 01:00,2,11,21",
    "2021-01-01 02:00,3,12,19",
    "2021-01-01 03:00,4,13,22",
]


def write(tmp_path, header=GOOD, rows=ROWS, name="d.csv"):
    p = tmp_path / name
    p.write_text(header + "\n".join(rows) + "\n")
    return p


def test_missing_file(tmp_path):
    with pytest.raises(DataError, match="no such file"):
        load_csv(tmp_path / "nope.csv", target="y")


def test_empty_file(tmp_path):
    p = tmp_path / "e.csv"
    p.write_text("")
    with pytest.raises(DataError, match="empty"):
        load_csv(p, target="y")


def test_header_only(tmp_path):
    p = write(tmp_path, rows=[])
    with pytest.raises(DataError, match="no data rows"):
        load_csv(p, target="y")


def test_missing_target_lists_columns(tmp_path):
    p = write(tmp_path)
    with pytest.raises(
        DataError, match=r"target column 'zz' not found; columns are 'a \[C\]'"
    ):
        load_csv(p, target="zz")


def test_missing_input(tmp_path):
    p = write(tmp_path)
    with pytest.raises(DataError, match=r"d\.csv: input column 'q' not found"):
        load_csv(p, target="y", inputs=["q"])


def test_duplicated_column_after_stripping(tmp_path):
    p = write(tmp_path, header="time,a [C],a [C] ,y [C]\n")
    with pytest.raises(
        DataError, match=r"duplicated column 'a \[C\]' \(columns 2 and 3\)"
    ):
        load_csv(p, target="y")


def test_ambiguous_name(tmp_path):
    p = write(tmp_path, header="time,temp out [C],temp in [C],y [C]\n")
    with pytest.raises(DataError, match="ambiguous"):
        load_csv(p, target="y", inputs=["temp"])


def test_role_overlap(tmp_path):
    p = write(tmp_path)
    with pytest.raises(DataError, match="both input and control"):
        load_csv(p, target="y", inputs=["a"], controls=["a"])
    with pytest.raises(DataError, match="also listed as an input"):
        load_csv(p, target="y", inputs=["y"])


def test_non_numeric_cell_names_column_and_row(tmp_path):
    rows = [*ROWS]
    rows[2] = "2021-01-01 02:00,3,oops,19"
    p = write(tmp_path, rows=rows)
    with pytest.raises(DataError) as err:
        load_csv(p, target="y")
    msg = str(err.value)
    assert str(p) in msg
    assert "'b [W]'" in msg
    assert "row 3 (line 4)" in msg
    assert "non-numeric value 'oops'" in msg


@pytest.mark.parametrize(
    ("cell", "what"),
    [("", "empty cell"), ("nan", "missing value"), ("inf", "infinite value")],
)
def test_missing_and_infinite_cells(tmp_path, cell, what):
    rows = [*ROWS]
    rows[1] = f"2021-01-01 01:00,{cell},11,21"
    p = write(tmp_path, rows=rows)
    with pytest.raises(DataError, match=rf"'a \[C\]', row 2 \(line 3\): {what}"):
        load_csv(p, target="y")


def test_first_bad_row_is_reported(tmp_path):
    rows = [*ROWS]
    rows[1] = "2021-01-01 01:00,1,x,21"
    rows[3] = "2021-01-01 03:00,y,13,22"
    p = write(tmp_path, rows=rows)
    with pytest.raises(DataError, match=r"'b \[W\]', row 2"):
        load_csv(p, target="y")


def test_drop_invalid_reports_count(tmp_path):
    rows = [*ROWS]
    rows[1] = "2021-01-01 01:00,1,x,21"
    p = write(tmp_path, rows=rows)
    with pytest.warns(DataWarning, match="dropped 1 of 4 rows"):
        ds = load_csv(p, target="y", drop_invalid=True)
    assert ds.n_dropped == 1
    assert len(ds) == 3


def test_duplicated_timestamp(tmp_path):
    rows = [*ROWS]
    rows[2] = "2021-01-01 01:00,3,12,19"
    p = write(tmp_path, rows=rows)
    with pytest.raises(
        DataError, match=r"'time', row 3 \(line 4\): timestamp .* duplicated"
    ):
        load_csv(p, target="y")


def test_non_monotonic_timestamp(tmp_path):
    rows = [*ROWS]
    rows[3] = "2021-01-01 00:30,4,13,22"
    p = write(tmp_path, rows=rows)
    with pytest.raises(DataError, match=r"row 4 .* earlier than the row before"):
        load_csv(p, target="y")


def test_unreadable_timestamp(tmp_path):
    rows = [*ROWS]
    rows[0] = "yesterday,1,10,20"
    p = write(tmp_path, rows=rows)
    with pytest.raises(
        DataError, match=r"'time', row 1 \(line 2\): cannot read 'yesterday'"
    ):
        load_csv(p, target="y")


def test_impossible_energyplus_date(tmp_path):
    p = tmp_path / "e.csv"
    p.write_text("Date/Time,a [C],y [C]\n 02/28,1,2\n 02/29,2,3\n")
    with pytest.raises(DataError, match=r"row 2 .* not a date in 2001"):
        load_csv(p, target="y")
    # A leap base year is the explicit way to read it.
    assert len(load_csv(p, target="y", base_year=2004)) == 2


def test_constant_target_is_an_error(tmp_path):
    rows = [r.rsplit(",", 1)[0] + ",20" for r in ROWS]
    p = write(tmp_path, rows=rows)
    with pytest.raises(DataError, match="target column 'y \\[C\\]' is constant"):
        load_csv(p, target="y")


def test_constant_input_noted_and_required_range(tmp_path):
    rows = [f"2021-01-01 0{i}:00,5,{10 + i},{20 + i % 3}" for i in range(4)]
    p = write(tmp_path, rows=rows)
    ds = load_csv(p, target="y")
    assert any("constant column" in n and "'a [C]'" in n for n in ds.notes)
    with pytest.raises(DataError, match="'a \\[C\\]' are constant; min-max scaling"):
        ds.require_range()


def test_too_few_rows(tmp_path):
    p = write(tmp_path)
    with pytest.raises(DataError, match="4 rows, at least 10 needed"):
        load_csv(p, target="y", min_rows=10)
    ds = load_csv(p, target="y")
    with pytest.raises(DataError, match="clustering needs at least 50"):
        ds.require_rows(50, "clustering")


def test_ragged_row_is_a_data_error(tmp_path):
    p = write(tmp_path, rows=[*ROWS, "2021-01-01 04:00,1,2,3,4,5"])
    with pytest.raises(DataError, match="not a readable CSV"):
        load_csv(p, target="y")


def test_short_row_is_missing_cell(tmp_path):
    p = write(tmp_path, rows=[*ROWS, "2021-01-01 04:00,1"])
    with pytest.raises(DataError, match=r"row 5 \(line 6\)"):
        load_csv(p, target="y")


def test_unknown_suffix(tmp_path):
    p = tmp_path / "d.xlsx"
    p.write_text("x")
    with pytest.raises(DataError, match="unknown file type"):
        load_csv(p, target="y")


def test_empty_header(tmp_path):
    p = write(tmp_path, header="time,,b,y\n")
    with pytest.raises(DataError, match="column 2 has an empty header"):
        load_csv(p, target="y")


def test_input_file_not_changed(tmp_path):
    p = write(tmp_path)
    before = p.read_bytes()
    load_csv(p, target="y")
    assert p.read_bytes() == before
