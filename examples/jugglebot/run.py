"""Calibrate the Jugglebot hexapod on its real mocap data, with one command.

    python examples/jugglebot/run.py [--out DIR]

Steps (all through the ``hexcal`` command line):

1. write the nominal design model ``jugglebot.toml`` (mm, degrees; readings are encoder
   revolutions, so gains and offsets are calibrated; the mocap frame ``T_B^W`` and the rigid-body
   frame ``T_D^A`` start unknown, at identity; quaternions are x, y, z, w);
2. convert the upstream CSV files in ``data/`` to hexcal measurement files (one session each);
3. calibrate on the 108-pose set with 6-fold cross-validation, and the design-geometry baseline
   (joints held at the design, only gains, offsets and frames fitted);
4. validate on the 60-pose set, another day, with ``--refit-session`` (mocap frame and leg
   offsets re-fitted; then the encoder gains too), in-sample and 5-fold cross-fitted;
5. calibrate again with the model terms chosen by cross-validation (``--terms auto``), and
   validate that model on the 60-pose set;
6. write the figures into ``README.md`` between the ``results`` markers.
"""

from __future__ import annotations

import argparse
import csv
import tomllib
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
DATA = HERE / "data"

# upstream hand-measured encoder scale, rev/mm (data/README); gains are their inverses, mm/rev
REV_PER_MM = np.array([13.21144, 14.0456, 13.8233, 14.124109, 14.16007, 14.03256]) * 1e-3
LOWEST_HEIGHT = 565.0  # mm, platform joint plane above the base joint plane at zero revolutions

# the implicit formulation (leg-length residuals): mocap noise ~0.1 mm / 0.05 deg propagated to the
# legs, plus 0.4 mm of leg noise (encoder and leg-model error); joint heights held at the design
# (with 78 mm of vertical travel they trade off against the leg offsets)
SETTINGS = ["--formulation", "implicit", "--sigma-position", "0.1", "--sigma-orientation", "0.05",
            "--sigma-leg", "0.4"]
HOLD_HEIGHTS = ["--fix", "base?.z", "--fix", "platform?.z"]


def design_joints():
    """Base and platform joints (6, 3) in mm, from the upstream compute_robot_geometry()."""
    g2, l1, l0 = 20.0, 8.6024446, 154.3012223
    g0, g1, l2 = 210.0 - g2 / 2, 120.0 - g2, 120.0 - l1
    n = np.arange(6)
    i1, i2 = n // 2, (n + 1) // 2
    b = np.radians(g0 + g1 * i1 + g2 * i2)
    a = np.radians(l0 + l1 * i1 + l2 * i2)
    base = np.column_stack([410.0 * np.cos(b), 410.0 * np.sin(b), np.zeros(6)])
    platform = np.column_stack([219.075 * np.cos(a), 219.075 * np.sin(a), np.zeros(6)])
    return base, platform


def write_model(path: Path) -> None:
    base, platform = design_joints()
    home = np.array([0.0, 0.0, LOWEST_HEIGHT])
    offsets = np.linalg.norm(platform + home - base, axis=1)  # leg lengths at zero revolutions
    rows = lambda a: "[" + ", ".join("[" + ", ".join(f"{v:.6f}" for v in r) + "]" for r in a) + "]"  # noqa: E731
    vec = lambda v: "[" + ", ".join(f"{x:.6f}" for x in v) + "]"  # noqa: E731
    path.write_text(f"""# Jugglebot nominal design geometry (data/README.md); lengths mm, angles deg
name = "jugglebot"

[units]
length = "mm"
angle = "deg"
euler = "xyz"
quaternion = "xyzw"

[frames]
world_base = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
platform_tool = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]

[joints]
base = {rows(base)}
platform = {rows(platform)}

[legs]
readings = "encoder"
gain = {vec(1.0 / REV_PER_MM)}
offset = {vec(offsets)}

[home]
pose = [0.0, 0.0, {LOWEST_HEIGHT}, 0.0, 0.0, 0.0]

[sessions]
per_session = ["world_base", "offsets"]
""", encoding="utf-8")


def convert(source: Path, target: Path, session: str) -> None:
    """Upstream columns -> hexcal columns (id, session, l1..l6, x y z, qx qy qz qw)."""
    with open(source, newline="") as f:
        rows = list(csv.DictReader(f))
    with open(target, "w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(["id", "session"] + [f"l{i}" for i in range(1, 7)] + ["x", "y", "z", "qx", "qy", "qz", "qw"])
        for k, r in enumerate(rows, start=1):
            w.writerow([f"{session}-{k}", session] + [r[f"leg_length_{i}"] for i in range(1, 7)]
                       + [r[f"position_{c}"] for c in "xyz"] + [r[f"orientation_{c}"] for c in "xyzw"])


def hexcal(*args) -> None:
    cmd = [sys.executable, "-m", "hexcal", *map(str, args)]
    print("$ hexcal " + " ".join(map(str, args)), flush=True)
    subprocess.run(cmd, check=True)


def figures(out: Path) -> str:
    cal = json.loads((out / "calibration" / "result.json").read_text())
    design = json.loads((out / "design" / "result.json").read_text())
    doc = json.loads((out / "validation" / "validation.json").read_text())
    gdoc = json.loads((out / "validation_gains" / "validation.json").read_text())
    val, crossed = doc["errors"], doc["cross_fitted"]["after (calibrated)"]
    gval, gcrossed = gdoc["errors"]["after (calibrated)"], gdoc["cross_fitted"]["after (calibrated)"]
    k = crossed["k"]
    refit = {p["name"]: p for p in gdoc["session_refit"]["parameters"]}
    day_gains = ", ".join(f"{refit[f'leg{i}.gain']['estimate'] - refit[f'leg{i}.gain']['nominal']:+.3f} "
                          f"± {refit[f'leg{i}.gain']['std']:.3f}" for i in range(1, 7))
    scatter = lambda c: (f"{c['pooled']['rms_legs']:.3f} mm (fold mean {c['mean']['rms_legs']:.3f} "  # noqa: E731
                         f"± {c['scatter']['rms_legs']:.3f} mm fold-to-fold)")
    cv, dcv = cal["cross_validation"]["pooled"], design["cross_validation"]["pooled"]
    after, before = val["after (calibrated)"], val["before (nominal)"]
    terms = json.loads((out / "terms" / "result.json").read_text())
    tdoc = json.loads((out / "terms_validation" / "validation.json").read_text())
    tgdoc = json.loads((out / "terms_validation_gains" / "validation.json").read_text())
    tval, tcrossed = tdoc["errors"]["after (calibrated)"], tdoc["cross_fitted"]["after (calibrated)"]
    tgcrossed = tgdoc["cross_fitted"]["after (calibrated)"]
    sel = terms["term_selection"]
    selection = "\n".join(
        f"| {c['terms']} | {c['added_parameters']} | {c['held_out_rms']:.3f} | {c['fold_scatter']:.3f} | "
        + (f"{c['gain']:.3f} (over {c['compared_with']})" if c["compared_with"] else "-")
        + f" | {'**selected**' if c['selected'] else 'no' if c['compared_with'] else 'baseline'} |"
        for c in sel["candidates"])
    tparams = {p["name"]: p for p in terms["parameters"]}
    scale = tomllib.loads((out / "terms" / "calibrated.toml").read_text())["terms"]["nonlinearity"]["scale"]
    coefficients = ", ".join(f"{tparams[f'leg{i}.nonlinearity.c2']['estimate']:.3f} ± {tparams[f'leg{i}.nonlinearity.c2']['std']:.3f}"
                             for i in range(1, 7)) if sel["selected"] == "nonlinearity:2" else "-"
    params = {p["name"]: p for p in cal["parameters"]}
    gains = ", ".join(f"{params[f'leg{i}.gain']['estimate']:.3f}" for i in range(1, 7))
    offsets = ", ".join(f"{params[f'leg{i}.offset']['estimate']:.2f}" for i in range(1, 7))
    folds = ", ".join(f"{f['errors']['rms_legs']:.3f}" for f in cal["cross_validation"]["folds"])
    line = lambda s: (f"| {s['rms_legs']:.3f} | {s['max_legs']:.3f} | {s['rms_position']:.3f} | {s['max_position']:.3f} "  # noqa: E731
                      f"| {s['rms_orientation']:.3f} | {s['max_orientation']:.3f} |")
    return f"""| model, data | RMS leg residual (mm) | max leg residual (mm) | RMS position (mm) | max position (mm) | RMS orientation (deg) | max orientation (deg) |
|---|---|---|---|---|---|---|
| design geometry, 108 set, 6-fold CV held-out | {line(dcv)[2:]}
| calibrated, 108 set, 6-fold CV held-out | {line(cv)[2:]}
| calibrated, 108 set, fit residuals | {line(cal['residuals']['after'])[2:]}
| nominal design (upstream gains), 60 set, session refit, in-sample | {line(before)[2:]}
| calibrated on 108, 60 set, session refit, in-sample | {line(after)[2:]}
| calibrated on 108, 60 set, session refit, {k}-fold cross-fitted | {line(crossed['pooled'])[2:]}
| calibrated on 108, 60 set, session refit with gains, in-sample | {line(gval)[2:]}
| calibrated on 108, 60 set, session refit with gains, {k}-fold cross-fitted | {line(gcrossed['pooled'])[2:]}
| calibrated with the selected terms ({sel['selected']}), 108 set, 6-fold CV held-out | {line(terms['cross_validation']['pooled'])[2:]}
| calibrated with the selected terms, 108 set, fit residuals | {line(terms['residuals']['after'])[2:]}
| calibrated with the selected terms on 108, 60 set, session refit, in-sample | {line(tval)[2:]}
| calibrated with the selected terms on 108, 60 set, session refit, {k}-fold cross-fitted | {line(tcrossed['pooled'])[2:]}
| calibrated with the selected terms on 108, 60 set, session refit with gains, {k}-fold cross-fitted | {line(tgcrossed['pooled'])[2:]}

Term selection (`--terms auto`, {sel['folds']}-fold cross-validated {sel['metric']}, mm; a candidate is kept
when its gain over the choice so far exceeds the fold-to-fold scatter of its own held-out error):

| terms | added parameters | held-out RMS | fold scatter | gain | kept |
|---|---|---|---|---|---|
{selection}

- Reading nonlinearity of the selected model, δ_i = c2_i·((L − L_home) / {scale:.2f} mm)², c2 per leg (mm, ± one standard deviation): {coefficients}.

- 6-fold cross-validation on the 108 set: held-out RMS leg residual per fold {folds} mm.
- 60 set, {k}-fold cross-fitted RMS leg residual: frame and offsets re-fitted {scatter(crossed)}; with the gains too {scatter(gcrossed)}.
- 60 set, encoder gains re-fitted (mm/rev) minus the 108 set's: {day_gains}.
- Fit: rank {cal['rank']} of {cal['n_parameters']} parameters, {cal['iterations']} iterations, {'converged' if cal['converged'] else 'not converged'}.
- Encoder gains (mm/rev): {gains}; leg offsets at zero revolutions (mm): {offsets}.
"""


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=HERE / "out", help="output folder (default: examples/jugglebot/out)")
    parser.add_argument("--no-readme", action="store_true", help="do not rewrite README.md")
    args = parser.parse_args(argv)
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    model = out / "jugglebot.toml"
    write_model(model)
    convert(DATA / "108_calibration_poses.csv", out / "measurements_108.csv", "108")
    convert(DATA / "60_calibration_poses.csv", out / "measurements_60.csv", "60")
    hexcal("calibrate", model, out / "measurements_108.csv", "--out", out / "calibration", "--cv", 6, "--force",
           *SETTINGS, *HOLD_HEIGHTS)
    hexcal("calibrate", model, out / "measurements_108.csv", "--out", out / "design", "--cv", 6, "--force",
           *SETTINGS, "--fix", "base*", "--fix", "platform?.*")
    hexcal("validate", out / "calibration" / "calibrated.toml", out / "measurements_60.csv", "--refit-session",
           "--nominal", model, "--quaternion-order", "xyzw", "--out", out / "validation", "--force", *SETTINGS)
    hexcal("validate", out / "calibration" / "calibrated.toml", out / "measurements_60.csv", "--refit-session",
           "--per-session", "world_base,offsets,gains", "--quaternion-order", "xyzw", "--out",
           out / "validation_gains", "--force", *SETTINGS)
    hexcal("calibrate", model, out / "measurements_108.csv", "--out", out / "terms", "--cv", 6, "--terms", "auto",
           "--force", *SETTINGS, *HOLD_HEIGHTS)
    hexcal("validate", out / "terms" / "calibrated.toml", out / "measurements_60.csv", "--refit-session",
           "--nominal", model, "--quaternion-order", "xyzw", "--out", out / "terms_validation", "--force", *SETTINGS)
    hexcal("validate", out / "terms" / "calibrated.toml", out / "measurements_60.csv", "--refit-session",
           "--per-session", "world_base,offsets,gains", "--quaternion-order", "xyzw", "--out",
           out / "terms_validation_gains", "--force", *SETTINGS)
    table = figures(out)
    print(table)
    if not args.no_readme:
        readme = HERE / "README.md"
        text = readme.read_text(encoding="utf-8")
        start, end = "<!-- results -->", "<!-- /results -->"
        head, rest = text.split(start, 1)
        readme.write_text(head + start + "\n" + table + rest[rest.index(end):], encoding="utf-8")


if __name__ == "__main__":
    main()
