"""The calibration report: contents, numbers, pass/fail, the commands, and a real browser
(headless Chromium) that must load every figure offline with no console error."""

import base64
from html import escape as html_escape
import json
import re
import shutil
import struct
from pathlib import Path

import numpy as np
import pytest

from hexcal.cli import main
from hexcal.identification import Calibrator
from hexcal.io.measurement_file import write_measurements
from hexcal.io.model_file import write_model
from hexcal.io.units import Units
from hexcal.model import docking_simulator
from hexcal.report import CalibrationRun
from hexcal.report.build import outliers
from hexcal.simulation import simulate_campaign
from hexcal.workspace import Box
from clirun import run

UNITS = Units("mm", "deg", "xyz")
SIGMA_P, SIGMA_O = 2e-5, np.radians(0.005)
FIGURES = ("convergence", "residuals", "parameters", "singular_values", "accuracy_vs_poses", "accuracy_map", "hexapod")
OUTLIER = "17"
CHROMIUM, CHROMEDRIVER = shutil.which("chromium"), shutil.which("chromedriver")


@pytest.fixture(scope="module")
def campaign():
    nominal = docking_simulator()
    camp = simulate_campaign(nominal, np.random.default_rng(21), n_poses=30, sigma_position=SIGMA_P,
                             sigma_orientation=SIGMA_O, box=Box(0.3, np.radians(8)))
    data = camp.measurements
    poses = data.poses.copy()
    poses[int(OUTLIER) - 1, :3, 3] += [2e-3, 0, 0]  # a 2 mm blunder (100 sigma)
    return nominal, type(data)(data.readings, poses, data.ids)


@pytest.fixture(scope="module")
def calibrated(campaign, tmp_path_factory):
    """A folder written by `hexcal calibrate --report`."""
    nominal, data = campaign
    d = tmp_path_factory.mktemp("report")
    write_model(d / "nominal.toml", nominal, UNITS)
    write_measurements(d / "measurements.csv", data, UNITS)
    with pytest.raises(SystemExit) as info:
        main(["calibrate", str(d / "nominal.toml"), str(d / "measurements.csv"), "--out", str(d / "cal"),
              "--sigma-position", "0.02", "--sigma-orientation", "0.005", "--cv", "3", "--report"])
    assert info.value.code == 0
    shutil.copy(d / "measurements.csv", d / "cal" / "measurements.csv")
    return d / "cal"


SI = {"µm": 1e-6, "mm": 1e-3, "m": 1.0, "mdeg": np.radians(1e-3), "deg": np.radians(1.0)}


def row_si(text: str, label: str) -> list[float]:
    """The numbers of the first table row of ``text`` labelled ``label``, in SI by the units in
    its table's headers (``RMS position [µm]``)."""
    at = text.index(f'<tr><td class="name">{label}</td>')
    head = text[text.rindex("<thead>", 0, at):text.index("</thead>", text.rindex("<thead>", 0, at))]
    units = re.findall(r"\[([^\]]+)\]</th>", head)
    row = text[at:text.index("</tr>", at)]
    values = [float(v) for v in re.findall(r"<td>([^<]*)</td>", row)]
    assert len(values) == len(units)
    return [v * SI[u] for v, u in zip(values, units)]


def png_size(data: bytes) -> tuple[int, int]:
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    return struct.unpack(">II", data[16:24])


def test_report_is_one_self_contained_file_with_every_section(calibrated):
    text = (calibrated / "report.html").read_text(encoding="utf-8")
    assert "Content-Security-Policy" in text and "default-src 'none'" in text
    assert not re.search(r"""(src|href)\s*=\s*["']?(https?:|//)""", text, re.I)
    assert "<script" not in text.lower() and "@import" not in text
    images = re.findall(r'<img src="data:image/png;base64,([^"]+)"', text)
    assert len(images) == len(FIGURES) == len(re.findall(r"<img ", text))
    for name in FIGURES:
        png = (calibrated / "figures" / f"{name}.png").read_bytes()
        assert base64.b64encode(png).decode() in images, name
        w, h = png_size(png)
        assert w > 300 and h > 200
        assert (calibrated / "figures" / f"{name}.svg").read_text().lstrip().startswith("<?xml")
    for title in ("Summary", "Provenance", "Held-out accuracy", "Convergence", "Residuals per pose", "Parameters", "Identifiability",
                  "Accuracy against number of poses", "Predicted accuracy map", "Nominal against calibrated hexapod"):
        assert f">{title}</h2>" in text, title


def test_report_numbers_come_from_the_calibration(calibrated):
    text = (calibrated / "report.html").read_text(encoding="utf-8")
    doc = json.loads((calibrated / "result.json").read_text())
    assert doc["rank"] == 42
    assert "<td class=\"name\">rank</td><td>42</td>" in text
    assert text.count("<tr><td class=\"name\">base") == 18 and text.count("<tr><td class=\"name\">leg") == 6
    for item in doc["unidentifiable"]:
        assert item["description"].replace("{", "{") in text.replace("&#x27;", "'")
    flagged = re.search(r"Outliers: ([^<]*)</p>", text).group(1).split(", ")
    assert OUTLIER in flagged and len(flagged) <= 3  # the planted blunder (least squares smears it a little)
    worst = max(doc["residuals"]["after"]["per_pose"], key=lambda r: r["position"])
    assert worst["id"] == OUTLIER
    after = doc["residuals"]["after"]  # mm in the files, shown in µm
    assert "max position [µm]" in text and f"<td>{after['max_position'] * 1e3:.4g}</td>" in text


def test_no_outlier_is_flagged_on_clean_data(campaign):
    nominal, _ = campaign
    camp = simulate_campaign(nominal, np.random.default_rng(5), n_poses=30, sigma_position=SIGMA_P,
                             sigma_orientation=SIGMA_O, box=Box(0.3, np.radians(8)))
    cal = Calibrator(sigma_position=SIGMA_P, sigma_orientation=SIGMA_O).fit(nominal, camp.measurements)
    assert outliers(CalibrationRun.from_calibrator(cal, UNITS, camp.measurements)) == set()


def test_report_command_pass_and_fail_against_a_spec(calibrated, capsys):
    before = (calibrated / "report.html").read_bytes()
    code, out, err = run(["report", calibrated, "--spec-position", "10"], capsys)
    assert code == 1 and "already holds report.html; use --force" in err
    assert (calibrated / "report.html").read_bytes() == before
    code, out, err = run(["report", calibrated, "--spec-position", "10", "--spec-orientation", "1", "--force"], capsys)
    assert code == 0, err
    assert "PASS" in out and 'class="verdict pass"' in (calibrated / "report.html").read_text()
    code, out, err = run(["report", calibrated, "--spec-position", "0.001", "--force"], capsys)
    assert code == 0, err
    assert "FAIL" in out and 'class="verdict fail"' in (calibrated / "report.html").read_text()


def test_report_with_a_measurement_plan(calibrated, campaign, tmp_path, capsys):
    from hexcal.io.measurement_file import write_legs
    from hexcal.kinematics import inverse_kinematics

    nominal, _ = campaign
    T = Box(0.3, np.radians(8)).random(nominal, 20, np.random.default_rng(4))
    q = inverse_kinematics(nominal, nominal.world_base @ T @ nominal.platform_tool)
    plan = tmp_path / "plan.csv"
    write_legs(plan, q, [f"P{i}" for i in range(20)], UNITS)
    code, _, err = run(["report", calibrated, "--plan", plan, "--force"], capsys)
    assert code == 0, err
    assert "the first n poses of the measurement plan" in (calibrated / "report.html").read_text()
    code, _, err = run(["report", calibrated, "--plan", tmp_path / "none.csv", "--force"], capsys)
    assert code == 1 and "none.csv" in err and err.count("\n") == 1


def test_report_without_measurements_explains_the_missing_curve(calibrated, tmp_path, capsys):
    d = tmp_path / "bare"
    d.mkdir()
    for name in ("result.json", "calibrated.toml"):
        shutil.copy(calibrated / name, d / name)
    code, out, err = run(["report", d], capsys)
    assert code == 0, err
    text = (d / "report.html").read_text(encoding="utf-8")
    assert len(re.findall(r"<img ", text)) == len(FIGURES) - 1
    assert "Full-pose measurements were not available" in text
    assert not (d / "figures" / "accuracy_vs_poses.png").exists()


def test_report_of_a_missing_folder_is_one_line(tmp_path, capsys):
    code, _, err = run(["report", tmp_path / "nothing"], capsys)
    assert code == 1 and err.count("\n") == 1 and "nothing" in err


@pytest.mark.parametrize("damage", ["not json", "no covariance", "no nominal"])
def test_report_of_a_damaged_result_is_one_line(calibrated, tmp_path, capsys, damage):
    d = tmp_path / "damaged"
    d.mkdir()
    shutil.copy(calibrated / "calibrated.toml", d / "calibrated.toml")
    doc = json.loads((calibrated / "result.json").read_text())
    if damage == "no covariance":
        del doc["covariance"]
    elif damage == "no nominal":
        del doc["parameters"][3]["nominal"]
    (d / "result.json").write_text("{oops" if damage == "not json" else json.dumps(doc))
    code, _, err = run(["report", d], capsys)
    assert code == 1 and err.count("\n") == 1 and "result.json" in err
    assert not (d / "report.html").exists()


def test_run_from_folder_rebuilds_the_nominal_model_and_covariance(calibrated, campaign):
    nominal, data = campaign
    run_ = CalibrationRun.from_folder(calibrated)
    for key in ("base_joints", "platform_joints", "leg_offsets", "world_base", "platform_tool"):
        np.testing.assert_allclose(getattr(run_.nominal, key), getattr(nominal, key), atol=1e-9, err_msg=key)
    cal = Calibrator(sigma_position=SIGMA_P, sigma_orientation=SIGMA_O).fit(nominal, data)
    np.testing.assert_allclose(run_.covariance, cal.covariance_, rtol=1e-4, atol=1e-6 * np.abs(cal.covariance_).max())
    assert run_.measurements.ids == cal.ids_
    box = run_.workspace_box()
    assert 0.25 < box.translation < 0.45 and np.radians(6) < box.rotation < np.radians(10)
    assert box == Box.spanned(run_.model, run_.measured_platform())


def _chrome(profile: Path):
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for a in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
              "--disable-component-update", "--disable-sync", "--no-first-run", f"--user-data-dir={profile}",
              "--window-size=1200,1000"):
        opts.add_argument(a)
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL", "performance": "ALL"})
    return webdriver.Chrome(service=Service(CHROMEDRIVER), options=opts)


def open_offline(driver, page: Path, screenshot: Path) -> dict:
    """Load ``page`` with the network emulated offline; return what the browser saw."""
    driver.set_network_conditions(offline=True, latency=0, download_throughput=0, upload_throughput=0)
    driver.get(page.as_uri())
    images = driver.execute_script(
        "return Array.from(document.images).map(i => ({src: i.src.slice(0, 30), complete: i.complete, "
        "width: i.naturalWidth}))")
    height = driver.execute_script("return document.documentElement.scrollHeight")
    driver.set_window_size(1200, min(height, 16000))
    driver.save_screenshot(str(screenshot))
    errors = [e for e in driver.get_log("browser") if e["level"] == "SEVERE"]
    requests = [json.loads(e["message"])["message"] for e in driver.get_log("performance")]
    urls = [m["params"]["request"]["url"] for m in requests if m["method"] == "Network.requestWillBeSent"]
    remote = [u for u in urls if not u.startswith(("file:", "data:", "chrome:", "about:", "devtools:"))]
    return {"images": images, "errors": errors, "remote": remote, "height": height}


@pytest.mark.skipif(CHROMIUM is None or CHROMEDRIVER is None,
                    reason="needs Debian's chromium and chromium-driver (.ci/run installs them)")
def test_report_renders_in_a_real_browser_offline(calibrated, tmp_path):
    driver = _chrome(tmp_path / "profile")
    try:
        seen = open_offline(driver, calibrated / "report.html", tmp_path / "report.png")
        assert len(seen["images"]) == len(FIGURES)
        assert all(i["complete"] and i["width"] > 0 for i in seen["images"]), seen["images"]
        assert seen["errors"] == []
        assert seen["remote"] == []
        assert seen["height"] > 3000  # every section laid out
        w, h = png_size((tmp_path / "report.png").read_bytes())
        assert w >= 1000 and h >= 3000
        # the same checks catch a page that needs the network
        bad = tmp_path / "bad.html"
        text = (calibrated / "report.html").read_text(encoding="utf-8")
        bad.write_text(text.replace("<figure>", '<figure><img src="https://example.com/x.png">', 1), encoding="utf-8")
        seen = open_offline(driver, bad, tmp_path / "bad.png")
        assert any(i["width"] == 0 for i in seen["images"])
        assert seen["errors"]  # blocked by the page's Content-Security-Policy
    finally:
        driver.quit()


@pytest.mark.parametrize("n", [5, 31])
def test_convergence_figure_takes_short_and_long_histories(n):
    from hexcal.report import figures

    history = [{"iteration": k, "rmspe": 10.0 ** -k, "rmsoe": 0.1 * 2.0 ** -k} for k in range(n)]
    fig = figures.convergence(history, Units("mm", "deg", "xyz"))
    ticks = fig.axes[0].get_xticks()
    if n <= 12:
        np.testing.assert_array_equal(ticks, np.arange(n))
    else:  # matplotlib's own ticks, on whole iterations
        assert 3 <= len(ticks) < n and np.all(ticks == np.round(ticks))
    assert np.all(fig.axes[1].lines[0].get_ydata() > 0)


def test_verdicts_compare_the_worst_figures_with_the_spec(calibrated):
    from hexcal.prediction import accuracy_map
    from hexcal.report import AccuracySpec
    from hexcal.report.build import verdicts

    run_ = CalibrationRun.from_folder(calibrated)
    T = run_.workspace_box().sample(run_.model, 200, seed=0).platform(run_.model)
    amap = accuracy_map(run_.model, run_.spec, run_.covariance, T)
    residual = run_.document["residuals"]["after"]["max_position"] * run_.units.length_scale
    predicted = float(amap.p95_position.max())
    assert verdicts(run_, None, amap) == []
    checks = verdicts(run_, AccuracySpec(position=1.001 * max(residual, predicted)), amap)
    assert [c[0] for c in checks] == ["max position residual after calibration",
                                      "worst predicted 95% position uncertainty"] and all(c[3] for c in checks)
    between = verdicts(run_, AccuracySpec(position=0.5 * (residual + predicted)), amap)
    assert [c[3] for c in between] == [residual < predicted, predicted < residual]
    assert len(verdicts(run_, AccuracySpec(position=1.0, orientation=1.0), amap)) == 4


def test_provenance_names_every_input_with_its_checksum(calibrated):
    import hashlib

    from hexcal.io.results import hexcal_version

    text = (calibrated / "report.html").read_text(encoding="utf-8")
    prov = json.loads((calibrated / "result.json").read_text())["provenance"]
    assert [f["role"] for f in prov["inputs"]] == ["model", "measurements"]
    for f, name in zip(prov["inputs"], ("nominal.toml", "measurements.csv")):
        data = (calibrated.parent / name).read_bytes()
        assert f["path"].endswith(name) and f["bytes"] == len(data)
        assert f["sha256"] == hashlib.sha256(data).hexdigest() and f["sha256"] in text
    assert prov["hexcal"] == hexcal_version() and re.fullmatch(r"\d{4}-\d\d-\d\dT\d\d:\d\d:\d\dZ", prov["date"])
    assert prov["command"].startswith("hexcal ") and prov["date"] in text
    assert "<td>20.00 µm</td>" in text and "<td>5.000 mdeg</td>" in text  # the sigmas of the fit


def test_banner_follows_the_fit_quality_convergence_and_spec(calibrated):
    from hexcal.report.build import banner

    run_ = CalibrationRun.from_folder(calibrated)  # the planted 2 mm blunder makes the fit suspect
    level, headline, reasons = banner(run_, None)
    assert level == "suspect" and "SUSPECT" in headline and reasons == run_.document["quality"]["reasons"] != []
    text = (calibrated / "report.html").read_text()
    assert '<div class="banner suspect">' in text and all(html_escape(r) in text for r in reasons)
    doc = json.loads(json.dumps(run_.document))
    doc["quality"] = {"status": "ok", "reasons": []}
    ok = CalibrationRun.from_document(doc, run_.model, run_.units)
    assert banner(ok, None) == ("ok", "Fit quality OK", [])
    assert banner(ok, True) == ("ok", "Fit quality OK and the accuracy spec is met", [])
    assert banner(ok, False)[0] == "failed"
    doc["converged"], doc["status"] = False, "iteration_limit"
    level, _, reasons = banner(CalibrationRun.from_document(doc, run_.model, run_.units), None)
    assert level == "suspect" and "iteration_limit" in reasons[0]


def test_held_out_section_shows_every_fold_and_the_pooled_errors(calibrated):
    text = (calibrated / "report.html").read_text(encoding="utf-8")
    cv = json.loads((calibrated / "result.json").read_text())["cross_validation"]
    held = text[text.index('id="held-out"'):text.index('id="convergence"')]
    assert held.count("<tr><td class=\"name\">fold ") == 3 and "pooled" in held
    assert "RMS position [µm]" in held
    mm, deg = 1e-3, np.radians(1.0)  # the files' units
    pooled = cv["pooled"]
    np.testing.assert_allclose(row_si(held, "pooled"), [pooled["rms_position"] * mm, pooled["max_position"] * mm,
                                                        pooled["rms_orientation"] * deg, pooled["max_orientation"] * deg],
                               rtol=5e-4)


def test_parameter_table_is_grouped_by_block(calibrated):
    text = (calibrated / "report.html").read_text(encoding="utf-8")
    params = json.loads((calibrated / "result.json").read_text())["parameters"]
    groups = re.findall(r'<tr class="group"><th colspan="\d+">([^<]+)</th>', text)
    assert groups == ["world_base"] + [f"leg {i}" for i in range(1, 7)] + ["platform_tool"]
    leg3 = text[text.index(">leg 3</th>"):text.index(">leg 4</th>")]
    assert re.findall(r'<td class="name">([^<]+)</td>', leg3) == ["leg3.offset"] + [
        f"{j}3.{c}" for j in ("platform", "base") for c in "xyz"]
    table = text[text.index('<tr class="group">'):]
    table = table[:table.index("</table>")]
    assert table.count("no (in the null space)") == sum(not p["identifiable"] for p in params)
    assert table.count("<td>yes</td>") == sum(p["identifiable"] for p in params)
    for name in ("world_base.x", "world_base.rz", "base2.y"):  # 4 digits in the unit that fits
        p = next(p for p in params if p["name"] == name)
        cells = re.search(rf'<td class="name">{name}</td>((<td>[^<]*</td>){{6}})', table).group(1)
        cells = re.findall(r"<td>([^<]*)</td>", cells)
        value, unit = cells[3].split()
        scale = 1e-3 if p["unit"] == "mm" else np.radians(1.0)
        assert float(value) * SI[unit] == pytest.approx((p["estimate"] - p["nominal"]) * scale, rel=5e-4)
        assert len(value.replace(".", "").replace("-", "").lstrip("0")) == 4


def test_accuracy_slices_agree_with_the_accuracy_map_through_home(calibrated):
    from hexcal.prediction import accuracy_map
    from hexcal.report.build import accuracy_slices

    run_ = CalibrationRun.from_folder(calibrated)
    box = run_.workspace_box()
    (dx, dy, sp, so), (t, pp, po) = accuracy_slices(run_, box, points=11)
    np.testing.assert_allclose(dx, np.linspace(-box.translation, box.translation, 11))
    # the plane's row through home is the profile along x; its column the profile along y
    np.testing.assert_allclose(sp[5], pp[0], rtol=1e-12)
    np.testing.assert_allclose(sp[:, 5], pp[1], rtol=1e-12)
    np.testing.assert_allclose(pp[:, 5], sp[5, 5], rtol=1e-12)
    np.testing.assert_allclose(po[:, 5], so[5, 5], rtol=1e-12)
    # an independent propagation at one off-axis pose (tilt about y at the box edge)
    T = Box.poses(run_.model, [[0, 0, 0, 0, box.rotation, 0]])
    amap = accuracy_map(run_.model, run_.spec, run_.covariance, T)
    np.testing.assert_allclose([pp[4, -1], po[4, -1]], [amap.sigma_position[0], amap.sigma_orientation[0]],
                               rtol=1e-10)
    assert sp.min() > 0 and sp.max() < 1e-3 and np.ptp(sp) > 0.05 * sp.max()  # structure, not a flat field


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    """The folder `hexcal demo` writes (both cases, with their reports)."""
    d = tmp_path_factory.mktemp("demo")
    with pytest.raises(SystemExit) as info:
        main(["demo", "--out", str(d), "--quiet"])
    assert info.value.code == 0
    return d


PDFTOTEXT, PDFINFO, PDFIMAGES = shutil.which("pdftotext"), shutil.which("pdfinfo"), shutil.which("pdfimages")


@pytest.mark.skipif(CHROMIUM is None or PDFTOTEXT is None,
                    reason="needs Debian's chromium and poppler-utils (.ci/run installs them)")
@pytest.mark.parametrize("case", ["tracker-noise", "paper-noise-free"])
def test_demo_report_prints_to_a_clean_pdf(demo, case, tmp_path):
    import subprocess

    page = demo / case / "report.html"
    doc = json.loads((demo / case / "result.json").read_text())
    pdf = tmp_path / "report.pdf"
    subprocess.run([CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", f"--user-data-dir={tmp_path / 'p'}",
                    "--no-pdf-header-footer", f"--print-to-pdf={pdf}", page.as_uri()],
                   check=True, capture_output=True, timeout=120)
    info = subprocess.run([PDFINFO, pdf], capture_output=True, text=True, check=True).stdout
    pages = int(re.search(r"Pages:\s+(\d+)", info).group(1))
    assert re.search(r"Page size:.*\(A4\)", info)  # A4, from the print stylesheet
    assert 6 <= pages <= 12
    # every figure drawn once, on one page: a figure cut by a page break would be drawn on two
    images = subprocess.run([PDFIMAGES, "-list", pdf], capture_output=True, text=True, check=True).stdout
    rows = [line.split() for line in images.splitlines()[2:] if line.strip()]
    assert len(rows) == len(FIGURES) and len({r[0] for r in rows}) == len(FIGURES)
    text = subprocess.run([PDFTOTEXT, "-layout", pdf, "-"], capture_output=True, text=True, check=True).stdout
    assert text.count("\f") == pages
    for title in ("Summary", "Provenance", "Held-out accuracy", "Parameters", "Predicted accuracy map"):
        assert title in text, title
    assert "Fit quality OK" in text and "held-out poses" in text
    for f in doc["provenance"]["inputs"]:  # whole, on one line
        assert re.search(rf"^\s*{f['role']}\s.*\s{f['sha256']}\s+{f['bytes']}$", text, re.M), f["role"]
    # no table cut at the page's edge: each parameter row reads whole, its last column included
    for p in doc["parameters"]:
        line = next(line for line in text.splitlines() if re.search(rf"(^|\s){re.escape(p['name'])}\s", line))
        assert line.rstrip().endswith("yes" if p["identifiable"] else "no (in the null space)"), line
    html_text = page.read_text(encoding="utf-8")
    held = html_text[html_text.index('id="held-out"'):]
    shown = row_si(held, "calibrated")[0]  # in the page; the PDF's text has the same digits
    assert shown == pytest.approx(doc["held_out"]["after"]["rms_position"], rel=5e-4)
    first = re.search(r'<td class="name">calibrated</td><td>([^<]*)</td>', held).group(1)
    assert re.search(rf"calibrated\s+{re.escape(first)}\s", text)


def _pose_correction_model():
    """The precision hexapod with a seeded order-2 pose correction in elevation and temperature."""
    from hexcal.model import precision_hexapod
    from hexcal.terms import PoseCorrection

    base = precision_hexapod()
    start = PoseCorrection.start(base, (("elevation", "temperature"), 2))
    rng = np.random.default_rng(12)
    coefficients = rng.normal(0, 2e-5, start.coefficients.shape)
    return base.with_term(start.replace(coefficients)), rng


def test_pose_correction_curve_is_the_models_offset_with_the_propagated_band():
    """The curve's values are the offset the model's forward kinematics gives under each grid
    condition, and its band the covariance of the coefficients propagated through central
    differences of that forward kinematics."""
    from hexcal.frames import pose_error
    from hexcal.kinematics import forward_kinematics
    from hexcal.parameters import ParameterSpec
    from hexcal.report.build import term_band
    from hexcal.terms import TermContext

    model, rng = _pose_correction_model()
    term = model.term("pose_correction")
    seen = {"elevation": np.radians(rng.uniform(20, 75, 30)), "temperature": rng.uniform(15, 25, 30)}
    curve = term.report_curve(None, TermContext(model, seen))
    grid = curve.x[:, 0]
    assert curve.x.shape == (101, 6) and np.all(curve.x == grid[:, None])
    assert grid[0] == seen["elevation"].min() and grid[-1] == seen["elevation"].max()
    assert all(np.array_equal(m, seen["elevation"]) for m in curve.measured)
    assert [p[0] for p in curve.panels] == ["x", "y", "z", "rx", "ry", "rz"]
    assert f"temperature held at {np.mean(seen['temperature']):.4g} degC" in curve.caption(UNITS)
    spec = ParameterSpec.for_model(model)
    sl = spec.slices()["pose_correction"]
    a = rng.normal(size=(sl.stop - sl.start,) * 2)
    cov = (a @ a.T + np.eye(len(a))) * 1e-12
    delta, sigma = term_band(term, curve, cov)

    conditions = {"elevation": grid, "temperature": np.full(len(grid), np.mean(seen["temperature"]))}
    q = np.tile(model.readings_for(model.home_lengths[None]), (len(grid), 1))  # the legs at home

    def offsets(m):  # (M, 6): the tool pose under the conditions relative to the pose at the reference ones
        at_reference = forward_kinematics(m, q, conditions=term.reference_conditions(len(grid))).poses
        return pose_error(at_reference, forward_kinematics(m, q, conditions=conditions).poses)

    np.testing.assert_allclose(delta.T, offsets(model), rtol=0, atol=1e-12)
    assert np.ptp(delta[2]) > 1e-5  # a curve, not a constant
    h = 1e-7
    J = np.stack([(offsets(spec.apply(model, e)) - offsets(spec.apply(model, -e))) / (2 * h)
                  for e in np.eye(spec.size)[sl] * h], axis=-1)  # (M, 6, P)
    propagated = np.sqrt(np.einsum("mip,pq,miq->im", J, cov, J))
    np.testing.assert_allclose(sigma, propagated, rtol=1e-6)
    without = term.report_curve(None, TermContext(model))  # no data: the reference +/- one scale
    np.testing.assert_allclose(without.x[[0, -1], 0], [-np.pi / 2, np.pi / 2])
    assert without.measured is None and "over its reference +/- one scale (no data)" in without.caption(UNITS)


def test_report_draws_the_pose_correction_against_its_condition(tmp_path, capsys):
    from hexcal.report import figures
    from hexcal.report.build import term_band
    from hexcal.terms import TermContext

    d = tmp_path / "sim"
    code, _, err = run(["simulate", "--design", "precision-hexapod", "--terms", "pose_correction:elevation/2",
                        "--poses", "30", "--seed", "2", "--sigma-position", "0.001", "--sigma-orientation", "0.001",
                        "--length-unit", "mm", "--out", d, "-q"], capsys)
    assert code == 0, err
    code, _, err = run(["calibrate", d / "nominal.toml", d / "measurements.csv", "--terms", "pose_correction:elevation/2",
                        "--sigma-position", "0.001", "--sigma-orientation", "0.001", "--out", d / "fit", "--report",
                        "-q"], capsys)
    assert code == 0, err
    text = (d / "fit" / "report.html").read_text(encoding="utf-8")
    assert ">Model terms</h2>" in text and 'alt="operating-condition pose correction"' in text
    assert len(re.findall(r"<img ", text)) == len(FIGURES) + 1
    png = (d / "fit" / "figures" / "terms.png").read_bytes()
    assert base64.b64encode(png).decode() in text and png_size(png)[0] > 300
    assert "against elevation, over the elevation range of the data" in text
    # the figure: one panel per axis, translations in mm and rotations in deg against elevation in deg
    run_ = CalibrationRun.from_folder(d / "fit", d / "measurements.csv")
    term = run_.model.term("pose_correction")
    curve = term.report_curve(None, TermContext(run_.model, run_.measurements.conditions))

    sl = run_.spec.slices()["pose_correction"]
    delta, sigma = term_band(term, curve, run_.covariance[sl, sl])
    fig = figures.term_curves(curve.x.T, delta, sigma, curve.measured, run_.units, curve)
    assert [ax.get_title() for ax in fig.axes] == ["x", "y", "z", "rx", "ry", "rz"]
    assert fig.axes[0].get_ylabel() == "offset [mm]" and fig.axes[3].get_ylabel() == "offset [deg]"
    assert fig.axes[3].get_xlabel() == "elevation [deg]"
    x_deg, z_mm = fig.axes[2].lines[0].get_data()
    np.testing.assert_allclose(x_deg, np.degrees(curve.x[:, 2]))
    np.testing.assert_allclose(z_mm, delta[2] / 1e-3)
    np.testing.assert_allclose(fig.axes[4].lines[0].get_ydata(), np.degrees(delta[4]))
    el = np.degrees(run_.measurements.conditions["elevation"])
    assert x_deg[0] == pytest.approx(el.min()) and x_deg[-1] == pytest.approx(el.max())
