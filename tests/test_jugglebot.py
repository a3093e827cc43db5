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
    return load("calibration/result.json"), load("design/result.json"), load("validation/validation.json")["errors"]


def test_data_and_licence_travel_with_the_example():
    for name in ("108_calibration_poses.csv", "60_calibration_poses.csv", "LICENSE"):
        assert (EXAMPLE / "data" / name).is_file()
    assert "MIT License" in (EXAMPLE / "data" / "LICENSE").read_text()


def test_cross_validated_leg_residual_beats_the_design_geometry(results):
    cal, design, _ = results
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
    _, _, val = results
    after, before = val["after (calibrated)"], val["before (nominal)"]
    assert after["rms_legs"] <= 0.35, after["rms_legs"]
    assert after["rms_position"] < 0.7 and after["rms_orientation"] < 0.2
    assert before["rms_legs"] > 3 * after["rms_legs"]
