"""Constraint CSV files: a repeated column, and numbers only in the decimal form."""

from __future__ import annotations

import io

import pytest

from laptraj import InputError, read_constraints


def read(text: str):
    return read_constraints(io.StringIO(text), "moves.csv", "csv")


@pytest.mark.parametrize("header", ["index,x,x,y", "index,x,y,index", "index,weight,x,weight",
                                    "index, x ,x,y"])
def test_a_repeated_column_is_refused_naming_the_file_line_and_column(header):
    cells = ",".join(["0"] + ["1.0"] * (header.count(",")))
    with pytest.raises(InputError, match=r"^moves\.csv:2: column '.*' appears more than once"):
        read(f"# moves\n{header}\n{cells}\n")


@pytest.mark.parametrize("cell", ["1_000", "0x10", "١٢", "1:30", "infinity", "nan", " "])
def test_a_cell_that_is_not_a_decimal_number_is_refused(cell):
    with pytest.raises(InputError, match=r"^moves\.csv:2: column 'x'"):
        read(f"index,x,y\n0,{cell},1.0\n")


@pytest.mark.parametrize("cell", ["1_0", "0x1", "1e400"])
def test_a_bad_index_cell_is_refused(cell):
    with pytest.raises(InputError, match=r"^moves\.csv:2: "):
        read(f"index,x,y\n{cell},1.0,1.0\n")


def test_good_cells_still_read():
    cset = read("index,x,y,weight\n0,1e3,-.5,2\nend, 7. ,+3,1\n")
    assert [c.position for c in cset.constraints] == [(1000.0, -0.5), (7.0, 3.0)]
