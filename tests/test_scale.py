"""Long files in bounded memory: the chunked table reader and the streaming writer give the same
rows, line numbers, messages and bytes as reading and writing the file in one go, and
`hexcal compensate` gives the same output whatever its chunk size. Small chunks on a few thousand
rows exercise every multi-chunk path; the 10^6-row figures are in benchmarks/bench_scale.py."""

import csv
import io
import os

import numpy as np
import pytest

import hexcal.io.tables as tables
from hexcal.cli.common import FileProgress, err_console
from hexcal.errors import InputFileError
from hexcal.io.measurement_file import write_poses
from hexcal.io.model_file import read_model
from hexcal.io.tables import TableWriter, iter_table, read_table, write_table
from hexcal.workspace import Box
from clirun import run





@pytest.fixture(scope="module")
def calibrated(calibrated):
    """The folder of the shared calibrated campaign."""
    return calibrated[0]

def targets_file(path, d, n, seed, ids=True):
    """``n`` random targets, with bad numbers, targets out of reach and comment and blank lines."""
    mf = read_model(d / "out" / "calibrated.toml")
    T = (mf.model.world_base @ Box(0.3, np.radians(8.0)).random(mf.model, n, np.random.default_rng(seed)) @ mf.model.platform_tool)
    write_poses(path, T, [f"t{k}" for k in range(n)], mf.units)
    lines = path.read_text().splitlines()
    for k in range(2, n, 97):
        cells = lines[k].split(",")
        cells[3] = str(float(cells[3]) + 2000.0)  # 2 m higher: out of reach
        lines[k] = ",".join(cells)
    for k in range(5, n, 211):
        lines[k] = lines[k].rsplit(",", 1)[0] + ",nan"
    lines[40:40] = ["# a comment", ""]
    if not ids:
        lines = [line.split(",", 1)[1] if line and not line.startswith("#") else line for line in lines]
    path.write_text("\r\n".join(lines) + "\r\n")
    return T


def test_chunks_are_the_rows_and_lines_of_the_whole_file(tmp_path):
    rng = np.random.default_rng(3)
    lines = ["# header comment", "a,b [mm],c"]
    for k in range(3000):
        lines.append(f"{rng.normal()!r},{k},\"q,{k}\"" if k % 7 else ("# skip" if k % 2 else ""))
    (tmp_path / "t.csv").write_text("\r\n".join(lines), encoding="utf-8-sig")
    whole = read_table(tmp_path / "t.csv")
    chunks = list(iter_table(tmp_path / "t.csv", chunk_rows=250))
    assert [len(c.rows) for c in chunks] == [250] * 10 + [len(whole.rows) - 2500]
    assert sum((c.rows for c in chunks), []) == whole.rows
    assert sum((c.lines for c in chunks), []) == whole.lines
    assert whole.rows[0][1:] == ["1", "q,1"]  # a quoted cell keeps its comma
    assert whole.lines[:2] == [4, 5] and whole.lines[-1] == len(lines)
    for c in chunks:
        assert c.header == ("a", "b", "c") and c.units == {"b": "mm"} and c.header_line == 2


def test_progress_reports_the_bytes_read(tmp_path):
    (tmp_path / "t.csv").write_text("a,b\n" + "".join(f"{k},{k}\n" for k in range(1000)))
    size = (tmp_path / "t.csv").stat().st_size
    seen = []
    chunks = list(iter_table(tmp_path / "t.csv", chunk_rows=300, progress=lambda *read: seen.append(read)))
    assert len(chunks) == 4 and len(seen) == 4
    assert all(total == size for _, total in seen) and seen[-1][0] == size
    assert [d for d, _ in seen] == sorted(d for d, _ in seen)


@pytest.mark.parametrize(
    "line, expected",
    [
        ("1,2", "expected 3 values as in the header, got 2"),
        ("1,2,3,4", "expected 3 values as in the header, got 4"),
    ],
)
def test_an_error_on_a_late_line_names_that_line(tmp_path, line, expected):
    rows = [f"{k},{k},{k}" for k in range(2500)]
    rows[2345] = line
    (tmp_path / "t.csv").write_text("x,y,z\n" + "\n".join(rows) + "\n")
    message = f"{tmp_path / 't.csv'}:2347: {expected}"
    with pytest.raises(InputFileError) as whole:
        read_table(tmp_path / "t.csv")
    assert str(whole.value) == message
    chunks = iter_table(tmp_path / "t.csv", chunk_rows=100)
    got = [next(chunks) for _ in range(23)]  # rows before the bad line arrive first
    assert got[-1].lines[-1] == 2301
    with pytest.raises(InputFileError) as chunked:
        list(chunks)
    assert str(chunked.value) == message


def test_undecodable_bytes_late_in_the_file(tmp_path):
    (tmp_path / "t.csv").write_bytes(b"x,y\n" + b"1,2\n" * 20000 + b"3,\xff\n")
    with pytest.raises(InputFileError, match=r"t\.csv: not a UTF-8 text file$"):
        list(iter_table(tmp_path / "t.csv", chunk_rows=1000))


def test_no_data_rows_fails_before_the_first_chunk(tmp_path):
    (tmp_path / "t.csv").write_text("# only\nx,y\n\n# comments\n")
    with pytest.raises(InputFileError, match="no data rows after the header"):
        next(iter_table(tmp_path / "t.csv", chunk_rows=10))


@pytest.mark.parametrize("fast", [True, False])
def test_writer_quotes_like_csv_and_round_trips_floats_exactly(tmp_path, monkeypatch, fast):
    """polars' writer (several columns) and the cell-by-cell one (forced here by a mixed-type
    column) write what Python's csv module reads back to the same cells and the same doubles."""
    rng = np.random.default_rng(7)
    x = np.concatenate([rng.normal(size=500) * 10.0 ** rng.integers(-300, 300, size=500),
                        [5e-324, -0.0, 1e308, 0.1, 1 / 3, np.inf, np.nan]])
    n = len(x)
    flags = rng.random(n) < 0.5
    names = [rng.choice(['a', 'b,c', 'say "hi"', ' pad ', 'é', '']) + str(k) for k in range(n)]
    keep = rng.random(n) < 0.7
    last = np.arange(n) if fast else [k if k % 2 else str(k) for k in range(n)]  # mixed: the cell-by-cell path
    write_table(tmp_path / "t.csv", ["name", "x", "flag", "masked", "n"],
                [names, x, flags, np.ma.masked_array(x, ~keep), last], ["note"])
    lines = (tmp_path / "t.csv").read_text(encoding="utf-8").split("\n")
    assert lines[:2] == ["# note", "name,x,flag,masked,n"] and lines[-1] == ""
    rows = list(csv.reader(lines[2:-1]))
    assert [r[0] for r in rows] == names and [r[4] for r in rows] == [str(k) for k in range(n)]
    assert [r[2] for r in rows] == ["true" if f else "false" for f in flags]
    assert [r[3] == "" for r in rows] == list(~keep)
    for col in (1, 3):
        got = np.array([float(r[col]) if r[col] else np.nan for r in rows])
        same = np.isfinite(x) & (keep if col == 3 else True)
        assert np.array_equal(got[same].view(np.int64), x[same].view(np.int64))  # bit for bit, -0.0 included
        assert np.isposinf(got[n - 2]) or col == 3 and not keep[n - 2]
    back = read_table(tmp_path / "t.csv")
    finite = np.isfinite(x)
    got = np.array([float(v) for v in back.strings("x")])
    assert np.array_equal(got[finite].view(np.int64), x[finite].view(np.int64))  # bit for bit, -0.0 included


def test_writer_chunks_concatenate_and_nothing_is_left_on_error(tmp_path):
    out = tmp_path / "sub" / "t.csv"
    with TableWriter(out, ["a", "b"]) as w:
        for s in range(0, 1000, 300):
            k = np.arange(s, min(s + 300, 1000))
            w.write([k, k * 0.5])
        assert not out.exists() and not out.parent.exists()  # nothing visible until close
        w.close(["done"])
    write_table(tmp_path / "one.csv", ["a", "b"], [np.arange(1000), np.arange(1000) * 0.5], ["done"])
    assert out.read_bytes() == (tmp_path / "one.csv").read_bytes()
    out.write_text("previous\n")
    with pytest.raises(KeyboardInterrupt):
        with TableWriter(out, ["a"]) as w:
            w.write([np.arange(10)])
            raise KeyboardInterrupt
    assert out.read_text() == "previous\n" and sorted(os.listdir(out.parent)) == ["t.csv"]


def compensate_run(calibrated, targets, out, capsys, chunk, monkeypatch, *extra):
    monkeypatch.setattr(tables, "CHUNK_ROWS", chunk)
    monkeypatch.setattr(FileProgress, "MIN_ROWS", 0)  # the progress bar path too
    return run(["compensate", calibrated / "out" / "calibrated.toml", targets, "-o", out, *extra], capsys)


@pytest.mark.parametrize("ids", [True, False])
def test_compensate_output_does_not_depend_on_the_chunk_size(calibrated, tmp_path, capsys, monkeypatch, ids):
    n = 3000
    targets_file(tmp_path / "targets.csv", calibrated, n, seed=5, ids=ids)
    check = ["--check", calibrated / "truth.toml"]
    one = compensate_run(calibrated, tmp_path / "targets.csv", tmp_path / "one.csv", capsys, 10**9, monkeypatch, *check)
    many = compensate_run(calibrated, tmp_path / "targets.csv", tmp_path / "many.csv", capsys, 257, monkeypatch, *check)
    assert one[0] == many[0] == 0, one[2] + many[2]
    assert (tmp_path / "one.csv").read_bytes() == (tmp_path / "many.csv").read_bytes()
    assert one[1].replace("one.csv", "many.csv") == many[1] and one[2] == many[2]
    table = read_table(tmp_path / "many.csv")
    assert table.strings("id") == ([f"t{k}" for k in range(n)] if ids else [str(k + 1) for k in range(n)])
    status = table.strings("status")
    bad = {k for k in range(n) if (k - 1) % 97 == 0 or (k - 4) % 211 == 0}  # file lines 2 + 97j, 5 + 211j
    # the targets reach beyond the calibration's measured box: those rows are extrapolated, not bad
    assert {k for k, s in enumerate(status) if s != "ok" and not s.startswith("extrapolated: ")} == bad
    assert f"{len(bad)} of {n} rows are bad" in many[2]
    assert f"targets targets.csv: {n} rows, " in (tmp_path / "many.csv").read_text().splitlines()[1]


def test_compensate_late_errors_name_the_line_and_write_nothing(calibrated, tmp_path, capsys, monkeypatch):
    targets_file(tmp_path / "targets.csv", calibrated, 2000, seed=6)
    lines = (tmp_path / "targets.csv").read_text().splitlines()
    (tmp_path / "cmd.csv").write_text("previous output\n")

    dup = list(lines)
    dup[1900] = "t3," + dup[1900].split(",", 1)[1]  # the id of a row 1,800 lines (several chunks) earlier
    (tmp_path / "dup.csv").write_text("\n".join(dup) + "\n")
    code, _, err = compensate_run(calibrated, tmp_path / "dup.csv", tmp_path / "cmd.csv", capsys, 100, monkeypatch)
    assert code == 1 and "cmd.csv: already exists; use --force" in err  # not overwritten unasked
    code, _, err = compensate_run(calibrated, tmp_path / "dup.csv", tmp_path / "cmd.csv", capsys, 100, monkeypatch,
                                  "--force")
    assert code == 1
    assert err.strip() == f"hexcal: error: {tmp_path / 'dup.csv'}:1901: duplicate id 't3' (first on line 5)"

    short = list(lines)
    short[1700] = short[1700].rsplit(",", 1)[0]
    (tmp_path / "short.csv").write_text("\n".join(short) + "\n")
    code, _, err = compensate_run(calibrated, tmp_path / "short.csv", tmp_path / "cmd.csv", capsys, 100, monkeypatch,
                                  "--force")
    assert code == 1
    assert err.strip() == f"hexcal: error: {tmp_path / 'short.csv'}:1701: expected 7 values as in the header, got 6"

    code, _, err = compensate_run(calibrated, tmp_path / "short.csv", tmp_path / "new" / "cmd.csv", capsys, 100,
                                  monkeypatch)
    assert code == 1
    assert (tmp_path / "cmd.csv").read_text() == "previous output\n"  # the old file untouched
    assert not (tmp_path / "new").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cmd.csv", "dup.csv", "short.csv", "targets.csv"]


def test_ik_and_fk_outputs_do_not_depend_on_the_chunk_size(calibrated, tmp_path, capsys, monkeypatch):
    """5,000 rows: one chunk runs the parallel forward kinematics, chunks of 700 the serial one."""
    model = calibrated / "out" / "calibrated.toml"
    mf = read_model(model)
    n = 5000
    T = (mf.model.world_base @ Box(0.3, np.radians(8.0)).random(mf.model, n, np.random.default_rng(8)) @ mf.model.platform_tool)
    T[::500, 2, 3] += 2.0  # out of the stroke limits: flagged, still solved
    write_poses(tmp_path / "poses.csv", T, [f"p{k}" for k in range(n)], mf.units)
    outputs = {}
    monkeypatch.setattr(FileProgress, "MIN_ROWS", 0)  # the progress bar path too (shown on a terminal only)
    monkeypatch.setattr(err_console, "_force_terminal", True)
    for chunk in (10**9, 700):
        monkeypatch.setattr(tables, "CHUNK_ROWS", chunk)
        legs, poses = tmp_path / f"legs-{chunk}.csv", tmp_path / f"poses-{chunk}.csv"
        code, out, err = run(["ik", model, tmp_path / "poses.csv", "-o", legs], capsys)
        assert code == 0 and "warning: 10 poses break a limit (stroke 10; see the status column): p0, p500, p1000," in err
        code, out2, err2 = run(["fk", model, legs, "-o", poses], capsys)
        assert code == 0, err2
        assert "wrote 5000 rows" in out and "wrote 5000 rows" in out2
        outputs[chunk] = legs.read_bytes(), poses.read_bytes(), err
    assert outputs[10**9] == outputs[700]
    back = read_table(tmp_path / "poses-700.csv")
    assert back.strings("id") == [f"p{k}" for k in range(n)] and set(back.strings("converged")) == {"true"}
    got = back.numbers(["x", "y", "z"]) * 1e-3
    np.testing.assert_allclose(got, T[:, :3, 3], atol=1e-9)  # the poses come back from their leg readings


def test_outputs_get_the_usual_permissions_and_refusals_are_one_line(tmp_path):
    from hexcal.errors import HexcalError
    from hexcal.io.atomic import write_text

    old = os.umask(0o027)
    try:
        write_text(tmp_path / "a.txt", "x")
        write_table(tmp_path / "t.csv", ["a"], [np.arange(3)])
    finally:
        os.umask(old)
    assert (tmp_path / "a.txt").stat().st_mode & 0o777 == 0o640  # not mkstemp's 0600
    assert (tmp_path / "t.csv").stat().st_mode & 0o777 == 0o640
    with pytest.raises(HexcalError, match=r"a.txt/b.csv: cannot write \(.+\)"):  # a file where a folder should be
        write_table(tmp_path / "a.txt" / "b.csv", ["a"], [np.arange(3)])
    with pytest.raises(HexcalError, match="cannot write"):
        write_text(tmp_path / "a.txt" / "c.txt", "x")
    assert sorted(os.listdir(tmp_path)) == ["a.txt", "t.csv"]


def test_fast_reader_gives_the_exact_readers_cells_lines_and_numbers(tmp_path, monkeypatch):
    """polars parses the plain chunks, the exact reader the others (comments, blank lines, quotes,
    CRLF): together they give what the exact reader gives for the whole file."""
    rng = np.random.default_rng(9)
    lines = ["\ufeff# made by a test", "id,x [mm],y"]
    for k in range(6000):
        lines.append(f"p{k},{rng.normal()!r},{rng.normal() * 1e-9!r}")
    lines[3000:3000] = ["# a comment in the middle", "", 'q1,"2.5",3']
    path = tmp_path / "t.csv"
    path.write_bytes(("\r\n".join(lines[:4000]) + "\n" + "\n".join(lines[4000:])).encode("utf-8"))
    exact = list(iter_table(path, chunk_rows=1000))
    monkeypatch.setattr(tables, "FAST_BYTES", 0)
    fast = list(iter_table(path, chunk_rows=1000))
    assert sum(t.columns is not None for t in fast) >= 4 and sum(t.columns is None for t in fast) >= 1
    for column in ("id", "x", "y"):
        assert sum((t.strings(column) for t in fast), []) == sum((t.strings(column) for t in exact), [])
    assert sum((list(t.lines) for t in fast), []) == sum((list(t.lines) for t in exact), [])
    got = np.concatenate([t.numbers(["x", "y"]) for t in fast])
    want = np.concatenate([t.numbers(["x", "y"]) for t in exact])
    assert np.array_equal(got, want) and fast[0].units == {"x": "mm"} and fast[0].header_line == 2


@pytest.mark.parametrize("bad, message", [
    ("p6,1.0,abc", "t.csv:9: column 'y': 'abc' is not a number"),
    ("p6,1.0,", "t.csv:9: column 'y' is empty"),
    ("p6,inf,1", "t.csv:9: column 'x': 'inf' is not a finite number"),
    ("p6,1.0", "t.csv:9: expected 3 values as in the header, got 2"),
    ("p3,1.0,2.0", "t.csv:9: duplicate id 'p3' (first on line 6)"),
])
def test_fast_reader_reports_the_exact_line(tmp_path, monkeypatch, bad, message):
    from hexcal.io.measurement_file import ids_of

    rows = [f"p{k},{k}.5,{k}" for k in range(20)]
    rows[6] = bad
    (tmp_path / "t.csv").write_text("# c\nid,x,y\n" + "\n".join(rows) + "\n")
    monkeypatch.setattr(tables, "FAST_BYTES", 0)
    with pytest.raises(InputFileError) as info:
        seen = set()
        for t in iter_table(tmp_path / "t.csv", chunk_rows=4):
            ids_of(t, seen)
            t.numbers(["x", "y"])
    assert str(info.value).endswith(message)
