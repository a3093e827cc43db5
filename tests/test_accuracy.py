"""Accuracy analysis: linearised propagation against the identification Jacobian, quasi-Monte
Carlo against brute force and against the linearisation (small and large tolerances), the
sensitivity ranking against one-at-a-time perturbation, the accuracy map against the
calibrator's predicted covariance, the tolerance file and the commands (including Ctrl-C)."""

import json
import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from hexcal import accuracy as acc
from hexcal.errors import InputFileError
from hexcal.frames import make_transform, position_orientation_errors
from hexcal.identification import Calibrator
from hexcal.io.model_file import write_model
from hexcal.io.tables import read_table
from hexcal.io.tolerance_file import read_tolerances
from hexcal.io.units import Units
from hexcal.jacobian import pose_jacobian
from hexcal.kinematics import forward_kinematics, joint_lengths
from hexcal.model import docking_simulator, precision_hexapod
from hexcal.parameters import ParameterSpec
from hexcal.prediction import accuracy_map
from hexcal.workspace import Box, BoxSample
from hexcal.simulation import simulate_campaign
from clirun import run
from tolerance_files import MACHINING, OVERRIDES

TOL_TOML = MACHINING + OVERRIDES



def inner_box(model):
    """A box well inside the strokes: 30% of the smallest half stroke in translation, and 30% of it
    over the mean platform-joint radius in rotation."""
    half = float(np.min(model.leg_max - model.leg_min)) / 2.0
    return Box(0.3 * half, 0.3 * half / float(np.mean(np.linalg.norm(model.platform_joints, axis=1))))

def realistic(spec):
    """Machining-class tolerances: 0.1 mm joints and offsets, 0.2 mm / 0.01 deg frames."""
    sigma = np.array([(np.radians(0.01) if n.split(".")[1].startswith("r") else 2e-4)
                      if n.startswith(("world_base", "platform_tool")) else 1e-4 for n in spec.names])
    return acc.Tolerances(spec, sigma, np.zeros(spec.size, bool))


def general_model(rng):
    """A docking simulator with non-identity frames and encoder readings (gains in the spec)."""
    m = docking_simulator()
    wb = make_transform(Rotation.from_rotvec([0.1, -0.2, 0.3]).as_matrix(), [0.1, 0.2, 0.3])
    pt = make_transform(Rotation.from_rotvec([0.2, 0.1, -0.3]).as_matrix(), [0.05, -0.1, 0.3])
    m = m.replace(world_base=wb, platform_tool=pt, readings="encoder", leg_gains=np.full(6, 1e-3),
                  leg_offsets=rng.normal(0, 0.01, 6))
    return m


def brute_force_errors(model, tol, ws, y):
    """Error magnitudes (S, N) of machines ``y`` through spec.apply and forward_kinematics."""
    P0 = ws.platform(model)
    D0 = model.world_base @ P0 @ model.platform_tool
    q = model.readings_for(joint_lengths(model, P0))
    pe, oe = [], []
    for row in y:
        fk = forward_kinematics(tol.spec.apply(model, row), q, P0)
        p, o = position_orientation_errors(D0, fk.poses)
        pe.append(p)
        oe.append(o)
    return np.array(pe), np.array(oe)


def test_linear_covariance_equals_pose_jacobian_propagation(rng):
    model = general_model(rng)
    spec = ParameterSpec.for_model(model)
    assert "leg1.gain" in spec.names
    tol = acc.Tolerances(spec, rng.uniform(0.5, 2.0, spec.size) * 1e-4, np.zeros(spec.size, bool))
    ws = inner_box(model).sample(model, 300, seed=4)
    lin = acc.linearised(model, tol, ws)
    P = ws.platform(model)
    J = pose_jacobian(model, spec, P, model.readings_for(joint_lengths(model, P)))
    C = J @ np.diag(tol.sigma**2) @ np.swapaxes(J, 1, 2)
    Cp, Co = C[:, :3, :3], C[:, 3:, 3:]
    # RMS: sqrt of the trace; the 95% point depends on the whole block (its trace and trace of square)
    np.testing.assert_allclose(lin.errors.position_rms, np.sqrt(np.trace(Cp, axis1=1, axis2=2)), rtol=1e-10)
    np.testing.assert_allclose(lin.errors.orientation_rms, np.sqrt(np.trace(Co, axis1=1, axis2=2)), rtol=1e-10)
    np.testing.assert_allclose(lin.errors.position_p95, acc.norm_quantile(Cp), rtol=1e-9)
    np.testing.assert_allclose(lin.errors.orientation_p95, acc.norm_quantile(Co), rtol=1e-9)
    assert lin.position.p95 == pytest.approx(acc.pooled_quantile(Cp), rel=1e-9)
    # each column's RMS norm over the poses: the sensitivity per unit parameter error
    gains = np.sqrt(np.stack([(J[:, :3] ** 2).sum(1).mean(0), (J[:, 3:] ** 2).sum(1).mean(0)], axis=1))
    np.testing.assert_allclose(lin.sensitivity.position_gain, gains[:, 0], rtol=1e-10, atol=1e-14)
    np.testing.assert_allclose(lin.sensitivity.orientation_gain, gains[:, 1], rtol=1e-10, atol=1e-14)


def kernel_case():
    """The precision hexapod with gains, distinct tolerances and 64 seeded box poses."""
    m = precision_hexapod()
    spec = ParameterSpec.for_model(m, gains=True)
    sigma = np.linspace(1e-5, 3e-5, spec.size)
    sigma[spec.slices()["gains"]] = 1e-4
    off = np.random.default_rng(7).uniform(-1, 1, (64, 6)) * np.array([0.004] * 3 + [0.01] * 3)
    return m, spec, sigma, np.arange(spec.size) % 3 == 0, BoxSample(Box(0.004, 0.01), off)


def test_linearised_kernel_reproduces_the_figures_of_the_literal_layout():
    """The numbers the kernel gave when it wrote its columns at the literal offsets 6 + 7 i,
    48 + j and 54 + i (recorded before it took them from the ParameterSpec)."""
    m, spec, sigma, uniform, ws = kernel_case()
    r = acc.linearised(m, acc.Tolerances(spec, sigma, uniform), ws)
    rel = dict(rtol=1e-12, atol=0)
    np.testing.assert_allclose([r.position.rms, r.position.p95, r.orientation.rms, r.orientation.p95],
                               [9.248015614073155e-05, 0.00015346403749397032, 0.0005327198959229942,
                                0.0008849861205709551], **rel)
    assert r.position.worst == 53
    np.testing.assert_allclose(r.errors.position_rms[:4], [9.321012338899588e-05, 9.322825727439292e-05,
                                                           9.242541252825785e-05, 9.171932905529027e-05], **rel)
    np.testing.assert_allclose(r.errors.orientation_p95[:4], [0.00089052755487917, 0.00089179098166297,
                                                              0.00088541387762015, 0.0008780005607817], **rel)
    k = [0, 5, 6, 9, 13, 48, 53, 54, 59]
    np.testing.assert_allclose(r.sensitivity.position_share[k], [
        1.1692379190920962e-02, 1.7814876698558815e-07, 1.0625185548473767e-02, 1.0072411060125821e-02,
        1.5233943777832083e-02, 8.0697905791978192e-02, 0.0, 3.6437274439252425e-02, 3.6247939443941016e-02],
        rtol=1e-10, atol=1e-18)
    np.testing.assert_allclose(r.sensitivity.orientation_gain[k], [
        0.0, 1.0, 5.373733298051636, 4.824528569057012, 5.373028372033006, 0.0, 1.0, 1.197332061970333,
        1.196277119197888], rtol=1e-10, atol=1e-18)


def test_linearised_kernel_follows_the_spec_block_order():
    """The same tolerances under a spec with its blocks in another order: the same pose errors, and
    each parameter's sensitivity at its own place."""
    m, spec, sigma, uniform, ws = kernel_case()
    shuffled = ParameterSpec(tuple(spec.blocks[i] for i in (3, 2, 0, 1)))
    perm = np.array([spec.index(n) for n in shuffled.names])
    a = acc.linearised(m, acc.Tolerances(spec, sigma, uniform), ws)
    b = acc.linearised(m, acc.Tolerances(shuffled, sigma[perm], uniform[perm]), ws)
    np.testing.assert_allclose(b.errors.position_rms, a.errors.position_rms, rtol=1e-13)
    np.testing.assert_allclose(b.errors.orientation_p95, a.errors.orientation_p95, rtol=1e-13)
    np.testing.assert_allclose(b.sensitivity.position_share, a.sensitivity.position_share[perm], rtol=1e-12,
                               atol=1e-20)
    np.testing.assert_allclose(b.sensitivity.orientation_gain, a.sensitivity.orientation_gain[perm], rtol=1e-12)
    assert [b.sensitivity.names[k] for k in b.sensitivity.position_order[:10]] == \
        [a.sensitivity.names[k] for k in a.sensitivity.position_order[:10]]


def test_batched_perturbation_equals_spec_apply(rng):
    model = general_model(rng)
    spec = ParameterSpec.for_model(model)
    y = rng.normal(0, 1e-2, (4, spec.size))
    arrays = acc.perturbed_arrays(model, spec, y)
    for s in range(4):
        m = spec.apply(model, y[s])
        for key in ("world_base", "platform_tool", "base_joints", "platform_joints", "leg_offsets", "leg_gains"):
            np.testing.assert_allclose(arrays[key][s], getattr(m, key), atol=1e-15, err_msg=key)


def test_monte_carlo_equals_brute_force_forward_kinematics(rng):
    model = general_model(rng)
    spec = ParameterSpec.for_model(model)
    sigma = rng.uniform(0.5, 2.0, spec.size) * 1e-3
    sigma[spec.slices()["gains"]] = 1e-7  # m per count, of gains of 1e-3
    tol = acc.Tolerances(spec, sigma, rng.random(spec.size) < 0.5)
    ws = inner_box(model).sample(model, 20, seed=5)
    n = 32
    res = acc.monte_carlo(model, tol, ws, n, seed=9, chunk=7)
    pe, oe = brute_force_errors(model, tol, ws, tol.sample(n, seed=9))
    np.testing.assert_allclose(res.errors.position_rms, np.sqrt(np.mean(pe**2, axis=0)), rtol=1e-9)
    np.testing.assert_allclose(res.errors.orientation_rms, np.sqrt(np.mean(oe**2, axis=0)), rtol=1e-9)
    np.testing.assert_allclose(res.errors.position_p95, np.quantile(pe, 0.95, axis=0), rtol=1e-9)
    assert res.n_failed == 0 and res.n_samples == n
    # the worst pose's 95% error is not the largest error drawn; both are reported, by name
    for s, e in ((res.position, pe), (res.orientation, oe)):
        assert s.worst_p95 == pytest.approx(np.quantile(e, 0.95, axis=0).max(), rel=1e-9)
        assert s.sampled_max == pytest.approx(e.max(), rel=1e-9) and s.sampled_max > s.worst_p95
    lin = acc.linearised(model, tol, ws)
    assert lin.position.sampled_max is None and lin.orientation.sampled_max is None


def test_sobol_samples_have_the_stated_distributions():
    spec = ParameterSpec.for_model(docking_simulator())
    sigma = np.full(spec.size, 2e-3)
    sigma[:6] = 0.0
    uniform = np.arange(spec.size) % 2 == 0
    y = acc.Tolerances(spec, sigma, uniform).sample(4096, seed=1)
    assert np.all(y[:, :6] == 0)
    np.testing.assert_allclose(y[:, 6:].std(axis=0), 2e-3, rtol=0.02)
    assert np.all(np.abs(y[:, uniform]) <= np.sqrt(3) * 2e-3 + 1e-15)
    np.testing.assert_allclose(np.abs(y[:, uniform][:, 3:]).max(axis=0), np.sqrt(3) * 2e-3, rtol=0.01)


@pytest.mark.parametrize("lam", [(1, 1, 1), (1, 0.3, 0.05), (1, 0.5, 0), (1, 0.02, 0.0), (2, 1, 0.2)])
def test_norm_quantile_of_a_gaussian_error(lam):
    rng = np.random.default_rng(3)
    z = rng.standard_normal((2_000_000, 3)) * np.sqrt(lam)
    Q = Rotation.random(random_state=4).as_matrix()
    C = Q @ np.diag(lam) @ Q.T
    exact = np.quantile(np.linalg.norm(z, axis=1), 0.95)
    assert abs(acc.norm_quantile(C[None])[0] / exact - 1) < 0.01


def test_pooled_quantile_of_a_mixture():
    rng = np.random.default_rng(5)
    C = np.array([np.diag(rng.uniform(0.1, 2.0, 3)) for _ in range(40)])
    z = rng.standard_normal((40, 50_000, 3)) * np.sqrt(np.diagonal(C, axis1=1, axis2=2))[:, None, :]
    exact = np.quantile(np.linalg.norm(z, axis=2), 0.95)
    assert abs(acc.pooled_quantile(C) / exact - 1) < 0.01


def test_linearised_and_monte_carlo_agree_for_small_tolerances():
    model = docking_simulator()
    spec = ParameterSpec.for_model(model)
    ws = inner_box(model).sample(model, 64, seed=3)
    tol = realistic(spec)
    lin, mc = acc.linearised(model, tol, ws), acc.monte_carlo(model, tol, ws, 4096, seed=1)
    for kind in ("position", "orientation"):
        a, b = getattr(lin, kind), getattr(mc, kind)
        assert abs(b.rms / a.rms - 1) < 0.01, kind
        assert abs(b.p95 / a.p95 - 1) < 0.05, kind
        assert abs(b.worst_p95 / a.worst_p95 - 1) < 0.05, kind
    # per pose as well, and the worst pose lies towards the workspace edge, as the paper expects
    np.testing.assert_allclose(mc.errors.position_rms, lin.errors.position_rms, rtol=0.05)
    assert lin.position.worst_edge > 0.8 and mc.position.worst_edge > 0.8


def test_linearisation_diverges_for_large_frame_tolerances():
    """Frame angle errors move the tool by 2 sin(theta/2) |p|, not theta |p|: the linearisation
    overestimates the position error more and more as the angle tolerances grow."""
    model = docking_simulator()
    spec = ParameterSpec.for_model(model)
    ws = inner_box(model).sample(model, 32, seed=3)
    angles = np.array([n.startswith(("world_base.r", "platform_tool.r")) for n in spec.names])
    ratios = []
    for s in (1e-3, 0.1, 0.3, 0.6):
        tol = acc.Tolerances(spec, np.where(angles, s, 0.0), np.zeros(spec.size, bool))
        lin, mc = acc.linearised(model, tol, ws), acc.monte_carlo(model, tol, ws, 2048, seed=1)
        assert mc.n_failed == 0
        ratios.append(mc.position.rms / lin.position.rms)
    print("Monte Carlo / linearised RMS position error at 0.001, 0.1, 0.3, 0.6 rad:", np.round(ratios, 4))
    assert abs(ratios[0] - 1) < 0.01 and abs(ratios[1] - 1) < 0.01  # agree up to 0.1 rad (6 deg)
    assert ratios[3] < 0.95  # more than 5% apart at 0.6 rad
    assert np.all(np.diff(ratios[1:]) < 0)


def test_sensitivity_ranking_matches_one_at_a_time_perturbation():
    model = precision_hexapod()
    spec = ParameterSpec.for_model(model)
    rng = np.random.default_rng(8)
    sigma = 1e-5 * 10 ** rng.uniform(0, 1.5, spec.size)  # distinct tolerances, 10 um to 0.3 mm
    sigma[[k for k, n in enumerate(spec.names) if ".r" in n]] *= 0.1  # rad
    tol = acc.Tolerances(spec, sigma, np.zeros(spec.size, bool))
    ws = inner_box(model).sample(model, 200, seed=6)
    sens = acc.sensitivity(model, tol, ws)
    # brute force: perturb each parameter alone by +/- sigma through the full kinematics
    y = np.concatenate([np.diag(sigma), -np.diag(sigma)])
    pe, oe = brute_force_errors(model, tol, ws, y)
    msp = (pe**2).mean(axis=1).reshape(2, -1).mean(axis=0)
    mso = (oe**2).mean(axis=1).reshape(2, -1).mean(axis=0)
    np.testing.assert_allclose(sens.position_share, msp / msp.sum(), atol=2e-4)
    np.testing.assert_allclose(sens.orientation_share, mso / mso.sum(), atol=2e-4)
    np.testing.assert_array_equal(sens.position_order[:15], np.argsort(-msp)[:15])
    np.testing.assert_array_equal(sens.orientation_order[:15], np.argsort(-mso)[:15])
    assert not np.array_equal(sens.position_order[:15], sens.orientation_order[:15])  # two rankings, not one
    assert sens.method == "linear"
    assert abs(sum(p for p, _ in sens.group_shares(spec).values()) - 1) < 1e-12
    np.testing.assert_array_equal(acc.linearised(model, tol, ws).sensitivity.position_share, sens.position_share)


def test_tolerance_file_groups_overrides_bounds_and_units(tmp_path):
    path = tmp_path / "tol.toml"
    path.write_text(TOL_TOML)
    spec = ParameterSpec.for_model(docking_simulator())
    tol = read_tolerances(path, spec, Units("m", "rad"))
    by = dict(zip(spec.names, tol.sigma))
    assert by["base1.x"] == pytest.approx(5e-5) and by["platform6.z"] == pytest.approx(5e-5)
    assert by["base3.z"] == pytest.approx(2e-4)
    assert by["leg2.offset"] == pytest.approx(5e-5 / np.sqrt(3)) and tol.uniform[spec.index("leg2.offset")]
    assert by["world_base.y"] == pytest.approx(1e-4) and by["platform_tool.rz"] == pytest.approx(np.radians(0.01))
    assert not tol.uniform[spec.index("base3.z")]
    # per-frame defaults take precedence over frame_*, wherever they stand; overrides still win
    path.write_text("[parameters]\n\"platform_tool.z\" = 0.3\n[defaults]\ntool_angle = 0.002\n"
                    "frame_position = 0.1\nframe_angle = 0.01\nbase_position = { bounds = 0.6 }\n"
                    "tool_position = 0.05\n")
    tol = read_tolerances(path, spec, Units("mm", "deg"))
    by = dict(zip(spec.names, tol.sigma))
    assert by["world_base.x"] == pytest.approx(6e-4 / np.sqrt(3)) and tol.uniform[spec.index("world_base.z")]
    assert by["world_base.rz"] == pytest.approx(np.radians(0.01))
    assert by["platform_tool.x"] == pytest.approx(5e-5) and not tol.uniform[spec.index("platform_tool.x")]
    assert by["platform_tool.z"] == pytest.approx(3e-4)
    assert by["platform_tool.ry"] == pytest.approx(np.radians(0.002))
    assert by["base1.x"] == 0.0
    # without [units], the model's units apply
    path.write_text("[defaults]\njoints = 0.1\n")
    assert read_tolerances(path, spec, Units("mm", "deg")).sigma[spec.index("base2.y")] == pytest.approx(1e-4)


@pytest.mark.parametrize("text, key", [
    ("[defaults]\njoint = 1\n", "defaults.joint"),
    ("[defaults]\ntool_angles = 1\n", "defaults.tool_angles"),
    ("[defaults]\ntool_angle = -1\n", "defaults.tool_angle"),
    ("[parameters]\n\"bse1.x\" = 1\n", "parameters.bse1.x"),
    ("[defaults]\njoints = -1\n", "defaults.joints"),
    ("[defaults]\njoints = \"a\"\n", "defaults.joints"),
    ("[parameters]\n\"base1.x\" = { bounds = [-1, 2] }\n", "parameters.base1.x.bounds"),
    ("[parameters]\n\"base1.x\" = { width = 1 }\n", "parameters.base1.x"),
    ("[units]\nlength = \"km\"\n[defaults]\njoints = 1\n", "units.length"),
    ("[tolerance]\njoints = 1\n", "tolerance"),
])
def test_tolerance_file_errors_name_file_and_key(tmp_path, text, key):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(InputFileError) as info:
        read_tolerances(path, ParameterSpec.for_model(docking_simulator()), Units())
    assert str(path) in str(info.value) and key in str(info.value)


def test_tolerance_file_that_is_all_zero_or_not_toml(tmp_path):
    spec = ParameterSpec.for_model(docking_simulator())
    for text in ("[defaults]\njoints = 0\n", "joints = = 1"):
        path = tmp_path / "t.toml"
        path.write_text(text)
        with pytest.raises(InputFileError, match="t.toml"):
            read_tolerances(path, spec, Units())


# -- commands -----------------------------------------------------------------------------------


@pytest.fixture
def model_files(tmp_path):
    model = tmp_path / "model.toml"
    write_model(model, docking_simulator(), Units("mm", "deg", "xyz"))
    tol = tmp_path / "tol.toml"
    tol.write_text(TOL_TOML)
    return model, tol


def test_accuracy_command_writes_the_library_figures(model_files, tmp_path, capsys):
    model, tol = model_files
    out = tmp_path / "acc"
    code, text, err = run(["accuracy", model, "--tolerances", tol, "--method", "both", "--samples", "256",
                           "--poses", "40", "--out", out], capsys)
    assert code == 0, err
    flat = " ".join(text.split())  # titles and headers may wrap
    assert "Sensitivity by position" in flat and "Sensitivity by orientation" in flat and "world_base.rx" in flat
    assert "max (" not in flat and "pose's 95%" in flat and "sampled" in flat  # table headers wrap column by column
    assert "shares from the linearised method, whatever --method" in flat
    doc = json.loads((out / "accuracy.json").read_text())
    m = docking_simulator()
    spec = ParameterSpec.for_model(m)
    t = read_tolerances(tol, spec, Units("mm", "deg"))
    ws = Box.default(m).sample(m, 40, seed=0)
    lin = acc.linearised(m, t, ws)
    assert doc["results"][0]["method"] == "linear"
    assert doc["results"][0]["position"]["rms"] == pytest.approx(lin.position.rms * 1e3, rel=1e-12)
    assert doc["results"][1]["samples"] == 256
    assert "max" not in doc["results"][0]["position"]
    assert doc["results"][0]["position"]["worst_pose_p95"] == pytest.approx(lin.position.worst_p95 * 1e3, rel=1e-12)
    assert doc["results"][0]["position"]["sampled_max"] is None
    mc = doc["results"][1]["orientation"]
    assert mc["sampled_max"] > mc["worst_pose_p95"] > mc["p95"]
    sens_doc = doc["sensitivity"]
    assert sens_doc["method"] == "linear" and "whatever --method" in sens_doc["note"]
    assert sens_doc["by_position"] == [spec.names[k] for k in lin.sensitivity.position_order]
    assert sens_doc["by_orientation"] == [spec.names[k] for k in lin.sensitivity.orientation_order]
    assert sens_doc["parameters"]["world_base.rz"]["orientation_share"] == pytest.approx(
        lin.sensitivity.orientation_share[spec.index("world_base.rz")], rel=1e-12)
    table = read_table(out / "accuracy.csv")
    np.testing.assert_allclose(table.numbers(["linear_position_rms"])[:, 0], lin.errors.position_rms * 1e3, rtol=1e-12)
    assert table.has("mc_position_p95") and len(table) == 40
    sens = read_table(out / "sensitivity.csv")
    assert sens.strings("parameter")[0] in ("world_base.rx", "world_base.ry")
    ranks = sens.numbers(["position_rank", "orientation_rank"])
    np.testing.assert_array_equal(ranks[:, 0], np.arange(1, spec.size + 1))
    assert sorted(ranks[:, 1]) == list(range(1, spec.size + 1))
    assert sens.strings("parameter")[int(np.argmin(ranks[:, 1]))] == spec.names[lin.sensitivity.orientation_order[0]]
    assert (out / "accuracy.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # outputs are not clobbered without --force
    code, _, err = run(["accuracy", model, "--tolerances", tol, "--out", out], capsys)
    assert code == 1 and "--force" in err


def test_accuracy_command_bad_tolerances_is_one_line(model_files, tmp_path, capsys):
    model, _ = model_files
    bad = tmp_path / "bad.toml"
    bad.write_text("[defaults]\nframes = 1\n")
    code, _, err = run(["accuracy", model, "--tolerances", bad], capsys)
    assert code == 1 and err.count("\n") == 1 and "defaults.frames" in err and "bad.toml" in err


def test_accuracy_map_command(tmp_path, capsys):
    nominal = docking_simulator()
    u = Units("mm", "deg", "xyz")
    model = tmp_path / "nominal.toml"
    write_model(model, nominal, u)
    camp = simulate_campaign(nominal, np.random.default_rng(3), n_poses=25, sigma_position=2e-5,
                             sigma_orientation=np.radians(0.005), box=Box(0.3, np.radians(8)))
    from hexcal.io.measurement_file import write_measurements

    meas = tmp_path / "measurements.csv"
    write_measurements(meas, camp.measurements, u)
    d = tmp_path / "cal"
    code, _, err = run(["calibrate", model, meas, "--out", d, "--sigma-position", "0.02",
                        "--sigma-orientation", "0.005"], capsys)
    assert code == 0, err
    out = tmp_path / "map.csv"
    code, text, err = run(["accuracy-map", d, "-o", out, "--poses", "60", "--plot", tmp_path / "map.png",
                           "--translation", "200", "--rotation", "5"], capsys)
    assert code == 0, err
    table = read_table(out)
    assert len(table) == 60
    cal = Calibrator(sigma_position=2e-5, sigma_orientation=np.radians(0.005)).fit(nominal, camp.measurements)
    ws = Box(0.2, np.radians(5)).sample(cal.model_, 60, seed=0)
    amap = accuracy_map(cal.model_, cal.spec_, cal.covariance_, ws.platform(cal.model_))
    np.testing.assert_allclose(table.numbers(["sigma_position"])[:, 0], amap.sigma_position * 1e3, rtol=1e-6)
    np.testing.assert_allclose(table.numbers(["p95_orientation"])[:, 0], np.degrees(amap.p95_orientation), rtol=1e-6)
    assert (tmp_path / "map.png").read_bytes()[:4] == b"\x89PNG"
    code, _, err = run(["accuracy-map", tmp_path / "nowhere", "-o", out], capsys)
    assert code == 1 and err.count("\n") == 1 and "nowhere" in err
    # the measurements read beside result.json are an input too
    (d / "measurements.csv").write_bytes(meas.read_bytes())
    before = (d / "measurements.csv").read_bytes()
    code, _, err = run(["accuracy-map", d, "-o", d / "measurements.csv", "--poses", "10"], capsys)
    assert code == 1 and "is also an input file" in err and (d / "measurements.csv").read_bytes() == before


def test_ctrl_c_during_monte_carlo_leaves_no_output(model_files, tmp_path):
    model, tol = model_files
    out = tmp_path / "acc"
    proc = subprocess.Popen(
        # Python's own SIGINT handler, as in a terminal, even when this test runs as a background job
        # (which starts with SIGINT ignored, and a child would inherit that)
        [sys.executable, "-c", "import signal; signal.signal(signal.SIGINT, signal.default_int_handler); "
         "from hexcal.cli import main; main()", "accuracy", str(model), "--tolerances", str(tol), "--method",
         "monte-carlo", "--samples", "2000000", "--poses", "100", "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env={**os.environ, "COLUMNS": "120", "PYTHONUNBUFFERED": "1"},
    )
    deadline = time.monotonic() + 60
    line = ""
    while "Monte Carlo:" not in line and time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line and proc.poll() is not None:
            break
    assert "Monte Carlo:" in line, proc.stderr.read()
    time.sleep(1.0)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "interrupted" in err
    assert not out.exists() or list(out.iterdir()) == []  # no partial file, not even a temporary one
