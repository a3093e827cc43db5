"""CSV tables: the lenient number parse of rows reported and skipped one at a time (as `hexcal
compensate` does), against the strict one that stops at the first bad cell."""

import numpy as np
import pytest

from hexcal.errors import InputFileError
from hexcal.io.tables import read_table


def test_numbers_or_problems_names_the_first_bad_cell_of_each_row(tmp_path):
    p = tmp_path / "t.csv"
    p.write_text("a,b,c\n1,2,3\n1,,x\n4,inf,5\n7,8,9e0\n")
    t = read_table(p)
    values, problems = t.numbers_or_problems(["a", "b", "c"])
    np.testing.assert_array_equal(values[[0, 3]], [[1, 2, 3], [7, 8, 9]])
    assert np.isnan(values[1, 1]) and np.isnan(values[1, 2]) and np.isinf(values[2, 1]) and values[2, 2] == 5
    assert problems == ["", "column b is empty", "column b: 'inf' is not a finite number", ""]
    with pytest.raises(InputFileError, match=r"t.csv:3: column 'b' is empty"):
        t.numbers(["a", "b"])


def test_prefetched_gives_the_items_in_order_and_raises_where_the_error_comes():
    from hexcal.io.tables import prefetched

    made = []

    def items(n, bad=None):
        for k in range(n):
            if k == bad:
                raise InputFileError("f.csv", "bad chunk", line=k)
            made.append(k)
            yield k

    assert list(prefetched(items(50))) == list(range(50))
    got = []
    with pytest.raises(InputFileError, match="bad chunk"):
        for k in prefetched(items(10, bad=4)):
            got.append(k)
    assert got == [0, 1, 2, 3]
    made.clear()
    for k in prefetched(items(100)):
        if k == 2:
            break
    assert made in ([0, 1, 2], [0, 1, 2, 3])  # at most one item made ahead
