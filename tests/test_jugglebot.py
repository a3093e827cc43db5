"""The Jugglebot real data (examples/jugglebot): cross-validated and next-day figures."""

import importlib.util
import json
from pathlib import Path

import pytest

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "jugglebot"


@pytest.fixture(scope="module")
def results(tmp_path_factory):
    spec = importlib.util.spec_from_file_location("jugglebot_example", EXAMPLE / "run.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    out = tmp_path_factory.mktemp("jugglebot")
    module.main(["--out", str(out), "--no-readme"])
    load = lambda p: json.loads((out / p).read_text())  # noqa: E731
    return (load("calibration/result.json"), load("design/result.json"), load("validation/validation.json")["errors"],
            load("validation/validation.json"), load("validation_gains/validation.json"),
            load("terms/result.json"), load("terms_validation/validation.json")["errors"],
            load("terms_validation_gains/validation.json"))


def test_data_and_licence_travel_with_the_example():
    for name in ("108_calibration_poses.csv", "60_calibration_poses.csv", "LICENSE"):
        assert (EXAMPLE / "data" / name).is_file()
    assert "MIT License" in (EXAMPLE / "data" / "LICENSE").read_text()


def test_cross_validated_leg_residual_beats_the_design_geometry(results):
    cal, design = results[:2]
    cv, dcv = cal["cross_validation"]["pooled"], design["cross_validation"]["pooled"]
    assert len(cal["cross_validation"]["folds"]) == 6
    assert cv["rms_legs"] <= 0.45, cv["rms_legs"]  # mm, held out
    assert cv["rms_legs"] < 0.8 * dcv["rms_legs"]
    assert cv["rms_legs"] < 1.1 / 2  # the data README's design-geometry figure is about 1.1 mm
    # held-out pose errors by forward kinematics, mm and degrees
    assert cv["rms_position"] < 1.2 and cv["rms_orientation"] < 0.25
    assert cal["quality"] == {"status": "ok", "reasons": []}  # real data of a clean campaign
    assert design["quality"]["status"] == "ok"
    gains = [p["estimate"] for p in cal["parameters"] if p["name"].endswith(".gain")]
    assert len(gains) == 6 and all(70.0 < g < 73.0 for g in gains)  # mm/rev, README: near 71-72


def test_next_day_with_session_refit(results):
    val = results[2]
    after, before = val["after (calibrated)"], val["before (nominal)"]
    assert after["rms_legs"] <= 0.35, after["rms_legs"]
    assert after["rms_position"] < 0.7 and after["rms_orientation"] < 0.2
    assert before["rms_legs"] > 3 * after["rms_legs"]


def test_next_day_cross_fitted_with_and_without_the_encoder_gains(results):
    """The session refit fitted on 4 of 5 folds of the 60 set and scored on the fifth: frame and
    offsets about 0.33 mm, the encoder gains too about 0.30 mm (issue aim: <= 0.31 mm)."""
    plain, gains = results[3], results[4]
    assert plain["per_session"] == ["world_base", "offsets"]
    assert gains["per_session"] == ["world_base", "offsets", "gains"]
    crossed, gcrossed = plain["cross_fitted"]["after (calibrated)"], gains["cross_fitted"]["after (calibrated)"]
    assert crossed["k"] == gcrossed["k"] == 5
    in_sample = plain["errors"]["after (calibrated)"]["rms_legs"]
    g_in_sample = gains["errors"]["after (calibrated)"]["rms_legs"]
    cf, gcf = crossed["pooled"]["rms_legs"], gcrossed["pooled"]["rms_legs"]
    assert 0.32 <= cf <= 0.34, cf  # mm
    assert gcf <= 0.30, gcf
    assert in_sample < cf and g_in_sample < gcf  # scored on its own poses, the refit is optimistic
    # the gains lower the held-out error in every fold (the same folds in both runs)
    assert [f["test_ids"] for f in crossed["folds"]] == [f["test_ids"] for f in gcrossed["folds"]]
    assert all(g["errors"]["rms_legs"] < f["errors"]["rms_legs"] for f, g in zip(crossed["folds"], gcrossed["folds"]))
    assert 0.01 < gcrossed["scatter"]["rms_legs"] < 0.05
    refit = {p["name"]: p for p in gains["session_refit"]["parameters"]}
    assert sorted(refit) == sorted([f"world_base.{c}" for c in ("x", "y", "z", "rx", "ry", "rz")]
                                   + [f"leg{i}.{k}" for i in range(1, 7) for k in ("offset", "gain")])
    z = [(refit[f"leg{i}.gain"]["estimate"] - refit[f"leg{i}.gain"]["nominal"]) / refit[f"leg{i}.gain"]["std"]
         for i in range(1, 7)]
    assert max(abs(v) for v in z) > 4  # the new day's gains differ from the 108 set's beyond their sigma


def test_selected_reading_nonlinearity_lowers_the_held_out_residual(results):
    """The quadratic reading term per leg is selected by 6-fold cross-validation and takes the
    held-out RMS leg residual from 0.444 mm to at most 0.35 mm; the cubic is rejected."""
    cal, terms, val = results[0], results[5], results[6]
    sel = terms["term_selection"]
    assert sel["selected"] == "nonlinearity:2" and sel["folds"] == 6
    rows = {c["terms"]: c for c in sel["candidates"]}
    assert rows["none"]["held_out_rms"] == pytest.approx(cal["cross_validation"]["pooled"]["rms_legs"], rel=1e-12)
    assert rows["nonlinearity:2"]["gain"] > 3 * rows["nonlinearity:2"]["fold_scatter"]
    assert not rows["nonlinearity:3"]["selected"] and rows["nonlinearity:3"]["gain"] < rows["nonlinearity:3"]["fold_scatter"]
    cv = terms["cross_validation"]["pooled"]
    assert cv["rms_legs"] <= 0.35, cv["rms_legs"]
    assert cv["rms_position"] < 0.75 and cv["rms_orientation"] < 0.16  # held out, mm and degrees
    # every leg bends the same way, each coefficient several standard deviations from zero
    c2 = [p for p in terms["parameters"] if p["name"].endswith(".nonlinearity.c2")]
    assert len(c2) == 6 and all(p["estimate"] > 3 * p["std"] for p in c2)
    # the next day, with only its session parameters re-fitted, is no worse than the geometric model's
    assert val["after (calibrated)"]["rms_legs"] <= 0.33
    # and with the day's encoder gains re-fitted too, cross-fitted over its poses: at most 0.31 mm
    crossed = results[7]["cross_fitted"]["after (calibrated)"]
    assert crossed["k"] == 5 and crossed["pooled"]["rms_legs"] <= 0.31, crossed["pooled"]["rms_legs"]
