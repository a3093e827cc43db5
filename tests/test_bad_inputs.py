"""The bad-input corpus in tests/data/bad/: every case runs one hexcal command on broken input and
must fail cleanly: the expected exit code (1 input or user error, 2 usage error), the expected
message on one stderr line (exit 1), no traceback, no output written and the inputs untouched.

Each case is a folder holding its input files and ``case.toml``:

    description = "what is wrong"
    args = ["calibrate", "model.toml", "meas.csv", "--out", "out"]   # paths relative to the folder
    exit = 1
    message = "meas.csv:3: column 'l2': 'abc' is not a number"       # exact substring of stderr
    absent = ["out"]               # output paths that must not exist afterwards
    shared = ["cal"]               # folders copied from _shared/ (a calibration output)
    folders = ["meas.csv"]         # empty folders to create (git does not keep them)
    [output_contains]              # exit 0 cases (accepted, bad rows flagged): the output says so
    file = "cmd.csv"
    text = "bad input: ..."
"""

import hashlib
import shutil
import tomllib
from pathlib import Path

import pytest

import hexcal.io.tables as tables
from hexcal.cli import main

CORPUS = Path(__file__).parent / "data" / "bad"
CASES = sorted(p.name for p in CORPUS.iterdir() if (p / "case.toml").is_file())


def snapshot(folder: Path) -> dict:
    """Relative path -> content hash (None for folders) of everything under ``folder``."""
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else None
            for p in sorted(folder.rglob("*"))}


def test_corpus_is_large():
    assert len(CASES) >= 40
    commands = {tomllib.loads((CORPUS / c / "case.toml").read_text())["args"][0] for c in CASES}
    assert commands >= {"calibrate", "validate", "ik", "fk", "simulate", "plan", "compensate", "export", "accuracy",
                        "accuracy-map", "report"}


@pytest.mark.parametrize("reader", ["exact", "fast"])
@pytest.mark.parametrize("name", CASES)
def test_bad_input(name, reader, tmp_path, monkeypatch, capsys):
    """Each case twice: CSV files read by the exact reader (as small files are), and by the fast
    one (as files of a megabyte and more are): the same message either way."""
    if reader == "fast":
        monkeypatch.setattr(tables, "FAST_BYTES", 0)
    case = tomllib.loads((CORPUS / name / "case.toml").read_text())
    work = tmp_path / name
    shutil.copytree(CORPUS / name, work, ignore=shutil.ignore_patterns("case.toml"))
    for shared in case.get("shared", []):
        shutil.copytree(CORPUS / "_shared" / shared, work / shared)
    for folder in case.get("folders", []):
        (work / folder).mkdir(parents=True)
    monkeypatch.chdir(work)
    before = snapshot(work)

    with pytest.raises(SystemExit) as info:
        main(case["args"])
    err = capsys.readouterr().err

    assert info.value.code == case["exit"], err
    assert "Traceback" not in err and "internal error" not in err
    assert case["message"] in err, err
    after = snapshot(work)
    if case["exit"] == 0:
        out = case["output_contains"]
        assert out["text"] in (work / out["file"]).read_text()
        after = {k: v for k, v in after.items() if not k.startswith(out["file"])}
        assert {k: v for k, v in after.items() if k in before} == before
        return
    if case["exit"] == 1:
        assert len(err.strip().splitlines()) == 1, err
        assert err.startswith("hexcal: error: ")
    else:  # click's usage error: usage line, help hint, then the error
        assert err.strip().splitlines()[-1].startswith("Error: "), err
    assert after == before  # nothing written, nothing changed
    for path in case.get("absent", []):
        assert not (work / path).exists()
