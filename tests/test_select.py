"""``hexcal select`` and ``calibrate --prior``: the comparison of candidate term sets on the user's
data (the same selection as ``calibrate --terms auto``), and priors from a file, with one-line
errors for bad prior files."""

import json
import tomllib

import numpy as np
import pytest
from clirun import run

from hexcal.io.measurement_file import write_measurements
from hexcal.io.model_file import write_model
from hexcal.io.units import Units
from hexcal.kinematics import inverse_kinematics
from hexcal.model import precision_hexapod
from hexcal.simulation import measure
from hexcal.terms import LegCompliance, PoseCorrection, ThermalGrowth, reading_nonlinearity
from hexcal.workspace import Box

U = Units("mm", "deg", "xyz")


@pytest.fixture(scope="module")
def planted(tmp_path_factory):
    """The precision hexapod with a quadratic reading nonlinearity in its truth (interferometric noise)."""
    tmp = tmp_path_factory.mktemp("planted")
    base = precision_hexapod()
    rng = np.random.default_rng(3)
    nl = reading_nonlinearity(base, 2)
    truth = base.with_term(nl.replace(rng.normal(0, 50e-6, (6, 1)))).replace(leg_offsets=rng.normal(0, 1e-4, 6))
    P = Box(0.015, np.radians(8)).random(base, 40, rng)
    data = measure(truth, inverse_kinematics(base, P), rng, sigma_position=1e-6, sigma_orientation=np.radians(0.001))
    write_model(tmp / "m.toml", base, U)
    write_measurements(tmp / "meas.csv", data, U)
    return tmp, ["--sigma-position", "0.001", "--sigma-orientation", "0.001"]


def test_select_prints_records_and_shares_the_selection_with_calibrate(planted, capsys):
    tmp, sig = planted
    code, out, err = run(["select", tmp / "m.toml", tmp / "meas.csv", *sig, "-o", tmp / "sel.json"], capsys)
    assert code == 0, err
    assert "Term selection: held-out RMS position error, 6-fold cross-validation (seed 0)" in out
    assert "selected terms: nonlinearity:2" in out and "nonlinearity:3 against nonlinearity:2: gain" in out
    assert not (tmp / "calibrated.toml").exists()
    doc = json.loads((tmp / "sel.json").read_text())
    sel = doc["term_selection"]
    assert [c["terms"] for c in sel["candidates"]] == ["none", "nonlinearity:2", "nonlinearity:3"]
    assert [c["verdict"] for c in sel["candidates"]] == ["baseline", "kept", "rejected"]
    none, two, three = sel["candidates"]
    assert none["held_out_rms"] > 3 * two["held_out_rms"] and two["gain"] > two["fold_scatter"]
    assert three["compared_with"] == "nonlinearity:2" and not three["gain"] > three["fold_scatter"]
    assert {f["role"] for f in doc["provenance"]["inputs"]} == {"model", "measurements"}
    # the terms these data cannot support are named, with what each would need
    assert sel["not_offered"] == {"compliance": LegCompliance.needs, "thermal": ThermalGrowth.needs,
                                  "pose_correction": PoseCorrection.needs}
    assert "not offered: thermal, which needs a temperature column (temperature, or t1 ... t6) that changes" in out
    # calibrate --terms auto runs the very same selection
    code, _, err = run(["calibrate", tmp / "m.toml", tmp / "meas.csv", *sig, "-o", tmp / "cal", "--terms", "auto"],
                       capsys)
    assert code == 0, err
    assert json.loads((tmp / "cal" / "result.json").read_text())["term_selection"] == sel
    code, _, err = run(["report", tmp / "cal"], capsys)
    page = (tmp / "cal" / "report.html").read_text()
    assert code == 0 and "Term selection (held-out RMS position error, 6-fold cross-validation, seed 0)" in page
    assert "nonlinearity:3 against nonlinearity:2: gain" in page
    # the file is not overwritten without --force; --json prints the document alone
    code, _, err = run(["select", tmp / "m.toml", tmp / "meas.csv", *sig, "-o", tmp / "sel.json"], capsys)
    assert code == 1 and "already exists; use --force" in err
    code, out, err = run(["select", tmp / "m.toml", tmp / "meas.csv", *sig, "--json", "--seed", "5", "--cv-folds", "4",
                          "--candidates", "none", "--candidates", "nonlinearity:2"], capsys)
    assert code == 0, err
    got = json.loads(out)["term_selection"]
    assert got["seed"] == 5 and got["folds"] == 4 and got["selected"] == "nonlinearity:2"
    assert [c["terms"] for c in got["candidates"]] == ["none", "nonlinearity:2"] and got["not_offered"] == {}
    code, out, err = run(["select", tmp / "m.toml", tmp / "meas.csv", *sig, "-q", "--cv-folds", "3"], capsys)
    assert code == 0 and out == "" and err == ""


@pytest.mark.parametrize("candidates, message", [
    ("none; bogus:2", "unknown term 'bogus'"),
    ("nonlinearity:1", "order must be at least 2"),
    ("none; none", "'none' is given twice"),
])
def test_select_refuses_bad_candidates(planted, capsys, candidates, message):
    tmp, sig = planted
    code, _, err = run(["select", tmp / "m.toml", tmp / "meas.csv", *sig, "--candidates", candidates], capsys)
    assert code == 2 and message in err and "Traceback" not in err


def test_calibrate_with_a_prior_records_it(planted, capsys):
    tmp, sig = planted
    (tmp / "prior.toml").write_text('[units]\nlength = "um"\n[parameters]\n"leg*.nonlinearity.c2" = 20\n'
                                    '"leg1.offset" = { value = 5, sigma = 1000 }\n')
    code, out, err = run(["calibrate", tmp / "m.toml", tmp / "meas.csv", *sig, "-o", tmp / "map", "--terms",
                          "nonlinearity:2", "--prior", tmp / "prior.toml", "--report"], capsys)
    assert code == 0, err
    assert "prior (" in out and "on 7 parameters" in out
    doc = json.loads((tmp / "map" / "result.json").read_text())
    prior = doc["prior"]
    assert prior["source"] == str(tmp / "prior.toml") and prior["rank_data"] == prior["rank_with_prior"] == doc["rank"]
    rows = {r["name"]: r for r in prior["parameters"]}
    assert set(rows) == {f"leg{i}.nonlinearity.c2" for i in range(1, 7)} | {"leg1.offset"}
    assert rows["leg1.nonlinearity.c2"]["sigma"] == pytest.approx(0.02) and rows["leg1.nonlinearity.c2"]["value"] == 0
    assert rows["leg1.offset"]["value"] == pytest.approx(0.005) and rows["leg1.offset"]["sigma"] == pytest.approx(1.0)
    assert all(0 < r["data_share"] <= 1 and not r["determined_by_prior"] for r in rows.values())
    assert "prior" in {f["role"] for f in doc["provenance"]["inputs"]}
    page = (tmp / "map" / "report.html").read_text()
    assert "prior (MAP fit)" in page and "Gaussian priors on 7 parameters" in page
    assert f"rank {doc['rank']}; set by the prior, not seen by the data:</p><p class=\"note\">none" in page
    # the calibrated model says which numbers a prior shaped, in its units (um), and reads back
    record = tomllib.loads((tmp / "map" / "calibrated.toml").read_text())["calibration"]["prior"]
    assert record["source"] == str(tmp / "prior.toml") and record["rank_with_prior"] == doc["rank"]
    assert record["parameters"] == [r["name"] for r in prior["parameters"]] and record["determined_by_prior"] == []
    assert record["value"] == pytest.approx([r["value"] for r in prior["parameters"]], abs=1e-12)
    assert record["sigma"] == pytest.approx([r["sigma"] for r in prior["parameters"]], rel=1e-12)
    code, _, err = run(["export", tmp / "map" / "calibrated.toml", "--format", "json", "-o", tmp / "m.json"], capsys)
    assert code == 0, err
    text = (tmp / "map" / "calibrated.toml").read_text()
    for edit, message in ((("[calibration.prior]", "[calibration.prior]\nsigmas = 1"),
                           "[calibration.prior].sigmas: unknown key (did you mean sigma?)"),
                          (("sigma = [", "sigma = [1, "), "[calibration.prior].sigma: expected 7 finite numbers")):
        (tmp / "bad.toml").write_text(text.replace(*edit))
        code, _, err = run(["export", tmp / "bad.toml", "--format", "json", "-o", tmp / "bad.json"], capsys)
        assert code == 1 and f"bad.toml: {message}" in err and not (tmp / "bad.json").exists(), err


@pytest.mark.parametrize("text, message", [
    ('[parameters]\n"leg1.nonlinarity.c2" = 0.01\n',
     "prior.toml: parameters.leg1.nonlinarity.c2: no parameter matches"),
    ('[parameters]\n"leg*.offset" = -0.01\n',
     "prior.toml: parameters.leg*.offset: expected a finite number >= 0, got -0.01"),
    ('[parameters]\n"leg2.offset" = { value = 1, sigma = -1 }\n',
     "prior.toml: parameters.leg2.offset.sigma: expected a finite number >= 0"),
    ('[units]\nlength = "inch"\n[defaults]\noffsets = 0.1\n', "prior.toml: units.length: unknown length unit 'inch'"),
    ('[parameters]\n"leg*.offset" = "0.1 mm"\n', "prior.toml: parameters.leg*.offset: expected a number, got '0.1 mm'"),
    ('[parameters]\n"leg*.offset" = { sigma = 0 }\n', "prior.toml: parameters.leg*.offset: a zero sigma"),
    ('[defaults]\noffset = 0.1\n', "prior.toml: defaults.offset: unknown group (did you mean offsets?)"),
    ('[units]\nlength = "mm"\n', "prior.toml: no parameter takes a prior"),
])
def test_bad_prior_files_give_one_line_errors(planted, capsys, text, message):
    tmp, sig = planted
    (tmp / "prior.toml").write_text(text)
    for command in (["calibrate", "-o", tmp / "bad"], ["select"]):
        code, _, err = run([*command[:1], tmp / "m.toml", tmp / "meas.csv", *sig, *command[1:], "--prior",
                            tmp / "prior.toml"], capsys)
        assert code == 1 and message in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp / "bad").exists()


def test_a_prior_on_a_term_only_one_candidate_has(planted, capsys):
    """Every key must name a parameter of some candidate; each candidate's fits take the entries on
    its own parameters."""
    tmp, sig = planted
    (tmp / "prior.toml").write_text('[parameters]\n"leg*.nonlinearity.c3" = 0.001\n')
    code, out, err = run(["select", tmp / "m.toml", tmp / "meas.csv", *sig, "--prior", tmp / "prior.toml", "--json"],
                         capsys)
    assert code == 0, err
    sel = json.loads(out)["term_selection"]
    assert sel["prior"]["parameters"] == [f"leg{i}.nonlinearity.c3" for i in range(1, 7)]
    assert sel["selected"] == "nonlinearity:2"
    code, _, err = run(["calibrate", tmp / "m.toml", tmp / "meas.csv", *sig, "-o", tmp / "c3", "--prior",
                        tmp / "prior.toml"], capsys)
    assert code == 1 and "parameters.leg*.nonlinearity.c3: no parameter matches" in err


def test_the_help_shows_the_library_default_candidates():
    from hexcal.cli.select import DEFAULT_CANDIDATES_TEXT
    from hexcal.selection import DEFAULT_CANDIDATES, terms_label

    assert DEFAULT_CANDIDATES_TEXT == "; ".join(terms_label(c) for c in DEFAULT_CANDIDATES)


def test_selection_reports_progress_over_folds_and_candidates():
    from hexcal.identification import Calibrator
    from hexcal.selection import select_terms

    base = precision_hexapod()
    rng = np.random.default_rng(1)
    data = measure(base, inverse_kinematics(base, Box(0.015, np.radians(8)).random(base, 24, rng)), rng,
                   sigma_position=1e-6, sigma_orientation=np.radians(0.001))
    seen = []
    sel = select_terms(Calibrator(sigma_position=1e-6, sigma_orientation=np.radians(0.001)), base, data,
                       [{}, {"nonlinearity": 2}], k=3, seed=2, progress=lambda done, total: seen.append((done, total)))
    assert seen == [(i, 6) for i in range(1, 7)] and sel.terms == {} and sel.seed == 2
