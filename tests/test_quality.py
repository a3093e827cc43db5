"""The fit-quality verdict: its thresholds, its place in every output, and the controller path
that refuses what it does not trust; and output folders that never mix two runs."""

import json
import numpy as np
import pytest
from scipy.stats import chi2

from clirun import run
from hexcal.identification import Calibrator
from hexcal.io.measurement_file import write_measurements
from hexcal.io.model_file import read_model, write_model
from hexcal.io.results import read_calibration
from hexcal.io.units import Units
from hexcal.model import docking_simulator
from hexcal.quality import SIGMA_FACTOR_FAILED, SIGMA_FACTOR_OK, assess, variance_band
from hexcal.workspace import Box
from hexcal.simulation import simulate_campaign

SP, SO = 20e-6, np.radians(0.005)
MM = Units("mm", "deg", "xyz")


@pytest.fixture(scope="module")
def camp():
    return simulate_campaign(docking_simulator(), np.random.default_rng(5), n_poses=40, sigma_position=SP,
                             sigma_orientation=SO, box=Box(0.2, np.radians(8.0)))


def fit(camp, data=None, **kw):
    kw = {"sigma_position": SP, "sigma_orientation": SO} | kw
    return Calibrator(**kw).fit(camp.nominal, camp.measurements if data is None else data)


def test_variance_band_is_the_chi_square_quantiles_widened():
    lo, hi, fail = variance_band(200)
    assert lo == pytest.approx(chi2.ppf(1e-3, 200) / 200 / SIGMA_FACTOR_OK**2)
    assert hi == pytest.approx(chi2.ppf(1 - 1e-3, 200) / 200 * SIGMA_FACTOR_OK**2)
    assert fail == pytest.approx(hi / SIGMA_FACTOR_OK**2 * SIGMA_FACTOR_FAILED**2)
    assert 0.079 < lo < 0.081 and 11 < hi < 13  # about 1/9 and 9 times the band of 200 dof (0.72 .. 1.34)


def test_verdict_follows_the_stated_sigmas(camp):
    """The same data with the sigmas stated right, 5 times and 30 times too small: ok, suspect
    (naming the factor), failed."""
    ok = fit(camp)
    assert assess(ok, MM).status == "ok" and assess(ok, MM).reasons == ()
    suspect = fit(camp, sigma_position=SP / 5, sigma_orientation=SO / 5)
    v = assess(suspect, MM)
    assert v.status == "suspect" and len(v.reasons) == 1
    assert "the sigmas are about 5.1 times too small" in v.reasons[0]  # the variance factor is 1.06 here
    assert suspect.variance_factor_ == pytest.approx(25 * ok.variance_factor_, rel=0.05)
    failed = assess(fit(camp, sigma_position=SP / 30, sigma_orientation=SO / 30), MM)
    assert failed.status == "failed" and "far above what the noise model allows" in failed.reasons[0]
    # sigmas stated too large only make the uncertainties conservative
    assert assess(fit(camp, sigma_position=SP * 30, sigma_orientation=SO * 30), MM).ok


def test_iteration_limit_is_suspect(camp):
    v = assess(fit(camp, max_iter=1), MM)
    assert v.status == "suspect"
    assert v.reasons[0] == ("the solver did not converge (iteration_limit: stopped after max_iter = 1 iterations "
                            "without converging)")


def test_unseen_combinations_are_suspect_but_a_fixed_gauge_remnant_is_not(camp):
    # poses without rotation: some joint combinations cannot be told from the frames
    flat = simulate_campaign(docking_simulator(), np.random.default_rng(6), n_poses=40, sigma_position=SP,
                             sigma_orientation=SO, box=Box(0.2, 0.0))
    cal = fit(flat)
    v = assess(cal, MM)
    assert cal.rank_ < 42 and v.status == "suspect" and v.reasons[-1].startswith(f"rank {cal.rank_}: the data cannot")
    # joint heights held (Jugglebot's setting): six in-plane rigid motions stay unseen by any data
    held = fit(camp, fixed=("base?.z", "platform?.z"))
    assert held.rank_ == len(held.names_) - 12 - 6 and assess(held, MM).ok


def test_residuals_beyond_the_machine_size_fail(camp):
    """A model of another machine (base 50% wider) fitted with frames only: the residuals are
    tens of centimetres, beyond 1% of the mean leg length."""
    big = camp.nominal.replace(base_joints=camp.nominal.base_joints * 1.5)
    cal = Calibrator(sigma_position=1.0, sigma_orientation=1.0, fixed=("base*", "platform?.*", "leg*")).fit(
        big, camp.measurements)
    v = assess(cal, MM)
    assert v.status == "failed"
    assert any("of the machine size" in r for r in v.reasons), v.reasons  # 62 mm against 41 mm
    assert any(r.startswith("RMS orientation residual") and r.endswith("exceeds 1 deg") for r in v.reasons)


def test_non_finite_residuals_fail(camp):
    cal = fit(camp)
    broken = cal.residuals_after_.__class__(np.full(len(cal.ids_), np.nan), cal.residuals_after_.orientation)
    cal.residuals_after_ = broken
    assert assess(cal, MM).reasons[0] == "the fit residuals are not finite (NaN or infinite)"


@pytest.fixture
def radians_file(tmp_path, camp):
    """A mm/deg model and a measurement file whose angles are radians."""
    write_model(tmp_path / "nominal.toml", camp.nominal, MM)
    rad = Units("mm", "rad", "xyz")
    write_measurements(tmp_path / "meas.csv", camp.measurements, rad)
    return tmp_path


def test_failed_calibration_is_written_marked_and_refused(radians_file, capsys):
    d = radians_file
    code, out, err = run(["calibrate", d / "nominal.toml", d / "meas.csv", "--out", d / "cal", "--report"], capsys)
    assert code == 4
    line = " ".join(err.strip().splitlines()[-1].split())  # after the solver's warning, the verdict
    assert line.startswith("hexcal: error: the calibration failed its quality check: the orientation residuals fall")
    assert "if the angles are in rad: check [units].angle" in line  # the cause first, then the reasons
    assert "; variance factor" in line
    assert "fit quality: failed" in out
    doc = json.loads((d / "cal" / "result.json").read_text())
    assert doc["quality"]["status"] == "failed" and any("angles are in rad" in r for r in doc["quality"]["reasons"])
    record = read_calibration(read_model(d / "cal" / "calibrated.toml"), "calibrated.toml")
    assert record.quality.to_dict() == doc["quality"]
    html = (d / "cal" / "report.html").read_text()
    assert '<div class="banner failed"><strong>Fit quality FAILED: do not load' in html and "angles are in rad" in html
    (d / "t.csv").write_text("x,y,z,rx,ry,rz\n0,0,4000,0,0,0\n")
    for command in (["compensate", d / "cal" / "calibrated.toml", d / "t.csv", "-o", d / "c.csv"],
                    ["export", d / "cal" / "calibrated.toml", "--format", "c-header", "-o", d / "m.h"],
                    ["validate", d / "cal" / "calibrated.toml", d / "meas.csv", "--refit-session"]):
        code, _, err = run(command, capsys)
        assert code == 1 and "the calibration is failed (the orientation residuals fall" in err, err
        assert "refusing to use it" in err
    code, _, err = run(["compensate", d / "cal" / "calibrated.toml", d / "t.csv", "-o", d / "c.csv",
                        "--accept-suspect"], capsys)
    assert code == 0 and "warning:" in err and "using a failed calibration" in " ".join(err.split())
    # the same file read as it was written passes, and its report's banner says so
    code, out, _ = run(["calibrate", d / "nominal.toml", d / "meas.csv", "--out", d / "ok", "--angle-unit", "rad",
                        "--report"], capsys)
    assert code == 0 and "fit quality: ok" in out
    ok = (d / "ok" / "report.html").read_text()
    assert '<div class="banner ok"><strong>Fit quality OK.</strong></div>' in ok and ok.count('class="banner') == 1


def test_suspect_calibration_warns(radians_file, capsys, camp):
    d = radians_file
    write_measurements(d / "meas.csv", camp.measurements, MM)
    code, _, err = run(["calibrate", d / "nominal.toml", d / "meas.csv", "--out", d / "cal", "--sigma-position",
                        str(SP * 1e3 / 5), "--sigma-orientation", str(np.degrees(SO) / 5)], capsys)
    assert code == 0
    assert "warning: the calibration is suspect: variance factor" in " ".join(err.split())
    code, _, err = run(["export", d / "cal" / "calibrated.toml", "--format", "json", "-o", d / "m.json"], capsys)
    assert code == 1 and "the calibration is suspect" in err


def test_a_folder_never_mixes_two_runs(radians_file, capsys):
    d = radians_file
    args = ["calibrate", d / "nominal.toml", d / "meas.csv", "--out", d / "cal", "--angle-unit", "rad"]
    assert run(args + ["--report"], capsys)[0] == 0
    figures = d / "cal" / "figures"
    drawn = sorted(p.name for p in figures.iterdir())
    assert "convergence.png" in drawn and "report.html" in {p.name for p in (d / "cal").iterdir()}
    (figures / "notes.txt").write_text("mine")
    (figures / "accuracy_vs_poses.svg").unlink()
    code, _, err = run(args, capsys)  # the earlier report would now contradict the result
    assert code == 1 and "already holds calibrated.toml, result.json, report.html" in err
    assert run(args + ["--force"], capsys)[0] == 0
    assert not (d / "cal" / "report.html").exists()
    assert sorted(p.name for p in figures.iterdir()) == ["notes.txt"]  # the user's file stays
    # a report with fewer figures than the last one removes the others
    assert run(args + ["--force", "--report"], capsys)[0] == 0
    (figures / "notes.txt").unlink()
    assert sorted(p.name for p in figures.iterdir()) == drawn
