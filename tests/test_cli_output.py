"""What every command prints: at 80 and at 200 columns no number is cut (no ``…`` anywhere) and no
line is wider than the terminal, every table column (or row) of numbers names its unit, and the
options follow one vocabulary.

The commands run in process, one after the other, on a simulated campaign (docking simulator,
tracker noise, millimetres and degrees), with ``COLUMNS`` set and the terminal width it gives
(rich reads ``COLUMNS`` once, when the consoles are made); the tables they build through
``hexcal.cli.display`` are recorded.
"""

import contextlib
import io
import json
import math
import re
import subprocess
import sys

import click
import pytest

from hexcal.cli import cli, common, display, main
from tolerance_files import MACHINING

# every command, in an order where each finds the files of the ones before
RUNS = [
    ("simulate", ["--out", "sim", "--poses", "150", "--seed", "3", "--sigma-position", "0.02",
                  "--sigma-orientation", "0.005", "--length-unit", "mm", "--angle-unit", "deg"]),
    ("calibrate", ["sim/nominal.toml", "sim/measurements.csv", "-o", "cal", "--cv", "3"]),
    ("select", ["sim/nominal.toml", "sim/measurements.csv", "-o", "selection.json", "--cv-folds", "3",
                "--candidates", "none; nonlinearity:2"]),
    ("validate", ["cal/calibrated.toml", "sim/measurements.csv", "--nominal", "sim/nominal.toml", "--per-pose"]),
    ("plan", ["sim/nominal.toml", "--poses", "10", "-o", "plan.csv", "--candidates", "400"]),
    ("ik", ["cal/calibrated.toml", "plan.csv", "-o", "legs.csv"]),
    ("fk", ["cal/calibrated.toml", "legs.csv", "-o", "poses.csv"]),
    ("compensate", ["cal/calibrated.toml", "plan.csv", "-o", "commands.csv", "--check", "sim/truth.toml"]),
    ("accuracy", ["sim/nominal.toml", "--tolerances", "tol.toml", "--poses", "300", "-o", "acc"]),
    ("accuracy-map", ["cal", "-o", "map.csv", "--poses", "300"]),
    ("export", ["cal/calibrated.toml", "--format", "json", "-o", "model.json"]),
    ("report", ["cal"]),
    ("demo", ["-o", "demo"]),
]
NUMBER = re.compile(r"^[-+]?(\d+\.?\d*|\.\d+)(e[-+]?\d+)?$")
UNIT = re.compile(r"\[[^\]]+\]")


@pytest.fixture(scope="module")
def outputs(tmp_path_factory):
    """``{columns: [(command, stdout, stderr, tables)]}`` of every command run at 80 and 200 columns."""
    results = {}
    for columns in (80, 200):
        work = tmp_path_factory.mktemp(f"cols{columns}")
        (work / "tol.toml").write_text(MACHINING)
        runs = []
        with pytest.MonkeyPatch.context() as mp:
            mp.chdir(work)
            mp.setenv("COLUMNS", str(columns))
            mp.setattr(common.console, "width", columns)
            mp.setattr(common.err_console, "width", columns)
            tables = []
            original = display._table

            def recording(title, headers, is_text, cells):
                tables.append({"title": None if title is None else str(title), "headers": headers, "text": is_text,
                               "cells": cells})
                return original(title, headers, is_text, cells)

            mp.setattr(display, "_table", recording)
            for name, args in RUNS:
                out, err = io.StringIO(), io.StringIO()
                with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
                    with pytest.raises(SystemExit) as exit_info:
                        main([name, *args])
                assert exit_info.value.code == 0, f"{name}: {err.getvalue()}"
                runs.append((name, out.getvalue(), err.getvalue(), list(tables)))
                tables.clear()
        results[columns] = runs
    return results


def test_every_command_is_run():
    assert {name for name, _ in RUNS} == set(cli.commands)


@pytest.mark.parametrize("columns", [80, 200])
def test_no_number_is_cut_and_every_line_fits(outputs, columns):
    for name, out, err, tables in outputs[columns]:
        assert "…" not in out + err, f"{name} at {columns} columns:\n{out}{err}"
        rows = [line for line in out.splitlines() if line.startswith("  ") or "───" in line]  # table lines
        wide = [line for line in rows if len(line) > columns]
        assert not wide, f"{name} at {columns} columns prints table lines wider than the terminal: {wide}"
    assert sum(len(t) for *_, t in outputs[columns]) >= 15  # the tables were recorded


@pytest.mark.parametrize("columns", [80, 200])
def test_every_number_has_its_unit_in_a_header(outputs, columns):
    """A column of numbers names its unit in its header (``[µm]``, ``[%]``; ``[1]`` dimensionless),
    or, in a table of one quantity per row, each row names its unit in its label."""
    for name, out, _, tables in outputs[columns]:
        for t in tables:
            headers, is_text, cells = t["headers"], t["text"], t["cells"]
            for k, (header, text) in enumerate(zip(headers, is_text)):
                if text:
                    continue
                numeric = [r for r in cells if NUMBER.match(r[k])]
                if not numeric:
                    continue
                if not UNIT.search(header):  # then every row of numbers must carry the unit in its label
                    labels = [r[0] for r in numeric]
                    assert is_text[0] and all(UNIT.search(label) for label in labels), (
                        f"{name}: table {t['title']!r}: column {header!r} holds numbers without a unit")
                for r in numeric:
                    digits = len(re.sub(r"^[-+]?0*\.?0*|e.*$|\.", "", r[k]))
                    assert digits <= 5 or "." not in r[k], f"{name}: {r[k]!r} has more than 4 significant digits"


def test_results_come_in_readable_units(outputs):
    """The tracker-noise residuals read in µm and mdeg, not as 3.4e-05 m."""
    out = dict((name, o) for name, o, *_ in outputs[80])
    assert re.search(r"RMS position\s+\[µm\]", out["calibrate"]) and "[mdeg]" in out["calibrate"]
    assert re.search(r"mean over folds: RMS position \d+\.\d+ µm, RMS orientation \d+\.\d+ mdeg", out["calibrate"])


def test_json_output_is_the_result_document(tmp_path):
    sim = ["simulate", "--out", tmp_path / "sim", "--poses", "60", "--seed", "4", "--sigma-position", "1e-5",
           "--sigma-orientation", "1e-4"]
    subprocess.run([sys.executable, "-m", "hexcal", *map(str, sim), "--quiet"], check=True, capture_output=True)
    done = subprocess.run([sys.executable, "-m", "hexcal", "calibrate", str(tmp_path / "sim" / "nominal.toml"),
                           str(tmp_path / "sim" / "measurements.csv"), "-o", str(tmp_path / "cal"), "--json"],
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    doc = json.loads(done.stdout)  # nothing but the document on stdout
    assert doc == json.loads((tmp_path / "cal" / "result.json").read_text())
    quiet = subprocess.run([sys.executable, "-m", "hexcal", "validate", str(tmp_path / "cal" / "calibrated.toml"),
                            str(tmp_path / "sim" / "measurements.csv"), "-q"], capture_output=True, text=True)
    assert quiet.returncode == 0 and quiet.stdout == ""
    done = subprocess.run([sys.executable, "-m", "hexcal", "validate", str(tmp_path / "cal" / "calibrated.toml"),
                           str(tmp_path / "sim" / "measurements.csv"), "--json"], capture_output=True, text=True)
    errors = json.loads(done.stdout)["errors"]["after (calibrated)"]
    assert math.isclose(errors["rms_position"], doc["residuals"]["after"]["rms_position"], rel_tol=1e-9)


def _writes(command: click.Command) -> bool:
    return any(p.name == "out" for p in command.params)


def test_one_option_vocabulary():
    """-o/--out for every output (--output still accepted, not shown), --force wherever something
    is written, -q/--quiet everywhere, --seed wherever something is drawn at random, --json on the
    commands that print results."""
    random = {"simulate", "plan", "accuracy", "accuracy-map", "demo", "select"}
    results = {"calibrate", "validate", "plan", "ik", "fk", "compensate", "accuracy", "accuracy-map", "select"}
    in_place = {"report"}  # writes DIR/report.html into the calibration folder it reads
    for name, command in cli.commands.items():
        params = {p.name: p for p in command.params}
        assert "quiet" in params and params["quiet"].opts == ["-q", "--quiet"], name
        if name not in in_place:
            out = params.get("out")
            assert out is not None, f"{name} has no -o/--out"
            assert out.opts == ["-o", "--out", "--output"], name
            record = out.get_help_record(click.Context(command))
            assert record[0].startswith("-o, --out ") and "--output" not in record[0], name
        if _writes(command) or name in in_place:
            assert "force" in params and params["force"].opts == ["--force"], name
        assert ("seed" in params) == (name in random), name
        if name in random:
            assert params["seed"].type is click.INT, name
        assert ("as_json" in params) == (name in results), name
        names = [o for p in command.params for o in getattr(p, "opts", [])]
        assert not [o for o in names if o in ("--output-dir", "--out-dir", "--overwrite", "--verbose")], name


def test_old_spelling_still_works(tmp_path):
    sim = ["simulate", "--output", str(tmp_path / "sim"), "--poses", "5", "-q"]
    done = subprocess.run([sys.executable, "-m", "hexcal", *sim], capture_output=True, text=True)
    assert done.returncode == 0 and (tmp_path / "sim" / "measurements.csv").is_file(), done.stderr


def test_help_is_complete_and_clean():
    for name, command in cli.commands.items():
        text = command.get_help(click.Context(command, info_name=name))
        assert "--quiet" in text and "--output" not in text, name


def test_validate_warns_when_the_model_is_not_calibrated(tmp_path, capsys):
    from clirun import run

    code, _, err = run(["simulate", "-o", tmp_path / "sim", "--poses", "20", "--seed", "2", "-q"], capsys)
    assert code == 0, err
    code, out, err = run(["validate", tmp_path / "sim" / "nominal.toml", tmp_path / "sim" / "measurements.csv"], capsys)
    assert code == 0 and "no [calibration] table: it looks like a nominal model" in err
    assert "after (calibrated)" in out  # the table still says which model is which


def test_choices_kept_light_for_the_help_match_the_library():
    """The few choice lists the help shows without importing the numerical modules are theirs."""
    from hexcal import model, planning, validation
    from hexcal.cli import plan, simulate, validate

    assert plan.CRITERIA == planning.CRITERIA
    assert validate.CV_FOLDS == validation.SESSION_FOLDS
    assert all(callable(getattr(model, name)) for name in simulate.DESIGNS.values())


def test_quiet_silences_export_and_validate_but_not_their_warnings(calibrated, tmp_path, capsys):
    """-q: nothing on stdout and no notes; the warnings still reach stderr, the files are written."""
    from clirun import run

    d, _ = calibrated
    cal, data, nominal = d / "out" / "calibrated.toml", d / "measurements.csv", d / "nominal.toml"
    for quiet in ([], ["-q"]):
        code, out, err = run(["export", nominal, "--format", "json", "-o", tmp_path / f"n{len(quiet)}.json", *quiet],
                             capsys)
        assert code == 0 and (tmp_path / f"n{len(quiet)}.json").is_file()
        assert (out == "") == bool(quiet) and "no [calibration] table: exporting an uncalibrated model" in err
        code, out, err = run(["validate", cal, data, "--nominal", nominal, "-o", tmp_path / f"v{len(quiet)}", *quiet],
                             capsys)
        assert code == 0 and (tmp_path / f"v{len(quiet)}" / "validation.json").is_file()
        assert (out == "") == bool(quiet) and ("Held-out errors" in out) != bool(quiet)


def test_quiet_silences_notes(calibrated, tmp_path, capsys):
    """A note (an aside on stderr, not a warning) goes with -q; without it, it is printed."""
    d, _ = calibrated
    for quiet in (False, True):
        with pytest.MonkeyPatch.context() as mp:
            seen = []
            mp.setattr(common.err_console, "print", lambda text, **kw: seen.append(text))
            ctx = click.Context(cli.commands["validate"])
            with ctx:
                common._set_quiet(ctx, None, quiet)
                common.note("the registration route estimates the target layout")
        assert seen == ([] if quiet else ["note: the registration route estimates the target layout"])


def test_no_command_takes_an_unused_quiet_argument():
    """-q/--quiet acts through the consoles: no command function has a ``quiet`` parameter to ignore."""
    import inspect

    for name, command in cli.commands.items():
        assert "quiet" not in inspect.signature(command.callback).parameters, name
        assert not next(p for p in command.params if p.name == "quiet").expose_value, name
