"""The user-mistake corpus in tests/data/mistakes/: every case is a realistic mistake (a misspelt
key, a spreadsheet export, a convention or unit the file leaves open) that must end in a clear
error or in a fit-quality verdict naming the cause, never in a model that the controller path
takes silently.

Each case is a folder holding its input files and ``case.toml`` (as in tests/data/bad/)::

    description = "what the user did"
    args = ["calibrate", "model.toml", "meas.csv", "--out", "out"]
    exit = 4           # 1: a one-line error, nothing written; 4: a failed calibration, written and
                       # marked failed; 0: the command ran and warned (fk)
    message = "..."    # exact substring of stderr, naming the cause and the fix

Whatever the exit, every ``calibrated.toml`` the case leaves behind is refused by ``compensate``
and ``export`` (exit 1, naming the verdict), and accepted with ``--accept-suspect``.
"""

import hashlib
import tomllib
import shutil
from pathlib import Path

import pytest

from hexcal.cli import main
from hexcal.io.model_file import read_model
from hexcal.io.results import read_calibration

CORPUS = Path(__file__).parent / "data" / "mistakes"
CASES = sorted(p.name for p in CORPUS.iterdir() if (p / "case.toml").is_file())


def snapshot(folder: Path) -> dict:
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else None
            for p in sorted(folder.rglob("*"))}


def run(args, capsys) -> tuple[int, str]:
    with pytest.raises(SystemExit) as info:
        main([str(a) for a in args])
    return info.value.code, capsys.readouterr().err


def test_corpus_is_large():
    assert len(CASES) >= 25
    exits = {tomllib.loads((CORPUS / c / "case.toml").read_text())["exit"] for c in CASES}
    assert exits == {0, 1, 4}


@pytest.mark.parametrize("name", CASES)
def test_mistake(name, tmp_path, monkeypatch, capsys):
    case = tomllib.loads((CORPUS / name / "case.toml").read_text())
    work = tmp_path / name
    shutil.copytree(CORPUS / name, work, ignore=shutil.ignore_patterns("case.toml"))
    monkeypatch.chdir(work)
    before = snapshot(work)

    code, err = run(case["args"], capsys)

    assert code == case["exit"], err
    assert "Traceback" not in err and "internal error" not in err
    assert case["message"] in " ".join(err.split()), err
    after = snapshot(work)
    assert {k: v for k, v in after.items() if k in before} == before  # inputs untouched
    if code == 1:
        assert len(err.strip().splitlines()) == 1 and err.startswith("hexcal: error: "), err
        assert after == before  # nothing written
    models = sorted(work.rglob("calibrated.toml"))
    if code == 4:
        assert err.strip().splitlines()[-1].startswith("hexcal: error: the calibration failed its quality check: ")
        assert models, "a failed calibration is written, marked failed"
    for model in models:
        record = read_calibration(read_model(model), model)
        assert record.quality.status in ("failed", "suspect")
        targets = work / "targets.csv"
        targets.write_text("x,y,z,rx,ry,rz\n0,0,4000,0,0,0\n")
        for command in (["compensate", model, targets, "-o", "cmd.csv"],
                        ["export", model, "--format", "linuxcnc", "-o", "machine.hal"]):
            code, err = run(command, capsys)
            assert code == 1 and "refusing to use it" in err, err
            assert f"the calibration is {record.quality.status}" in err
        code, err = run(["export", model, "--format", "json", "-o", "model.json", "--accept-suspect"], capsys)
        assert code == 0 and f"using a {record.quality.status} calibration" in " ".join(err.split()), err
