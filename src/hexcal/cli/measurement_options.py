"""Options shared by ``calibrate`` and ``validate``: measurement types, sessions, weights, loss."""

from __future__ import annotations

from pathlib import Path

import click

from ..errors import HexcalError, IdentificationError
from ..io.units import QUATERNION_ORDERS
from .common import DEFAULT_SIGMA_ORIENTATION, DEFAULT_SIGMA_POSITION, data_units


def measurement_options(f):
    """``--points``, ``--quaternion-order``, ``--formulation``, sigmas, ``--per-session``, ``--loss``."""
    options = [
        click.option("--points", "points_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
                     help="Point-target file (pose_id, target, x, y, z); MEASUREMENTS.csv then holds the leg "
                          "readings (id, l1..l6, optional session)."),
        click.option("--quaternion-order", type=click.Choice(QUATERNION_ORDERS), default=None,
                     help="Order of quaternion columns: xyzw (scalar last) or wxyz (scalar first) "
                          "[default: the model file's [units].quaternion]."),
        click.option("--formulation", type=click.Choice(["forward", "implicit"]), default="forward", show_default=True,
                     help="Pose residuals through forward kinematics, or leg-length residuals of the measured poses."),
        click.option("--sigma-position", type=float, default=None,
                     help="Std. dev. of measured positions, model length units [default: 10 um]."),
        click.option("--sigma-orientation", type=float, default=None,
                     help="Std. dev. of measured orientations, model angle units [default: 0.01 deg]."),
        click.option("--sigma-point", type=float, default=None,
                     help="Std. dev. of measured target coordinates, model length units [default: --sigma-position]."),
        click.option("--sigma-leg", type=float, default=None,
                     help="Implicit formulation: leg-length noise besides the pose noise, model length units [default: 0]."),
        click.option("--targets-route", type=click.Choice(["direct", "registration"]), default="direct", show_default=True,
                     help="Point targets: fit the points directly, or register a pose per measurement first (>= 3 targets)."),
        click.option("--per-session", default=None, metavar="LIST",
                     help="Comma list of per-session parameters: world_base, offsets, gains (encoder gains; "
                          "needs a spread of strut lengths in each session) [default: the model file's "
                          "[sessions].per_session, else world_base,offsets]."),
        click.option("--loss", type=click.Choice(["linear", "huber", "cauchy"]), default="linear", show_default=True,
                     help="Least squares, or a robust loss that flags and drops outlier poses."),
        click.option("--outlier-level", type=click.FloatRange(0, 0.5, min_open=True, max_open=True), default=1e-3,
                     show_default=True,
                     help="Robust loss: a pose is an outlier when its chi-square tail probability is below this. "
                          "About level times the number of poses are flagged by chance: use 1e-6 for large "
                          "campaigns."),
    ]
    for option in reversed(options):
        f = option(f)
    return f


def per_session_kinds(mf, text, model_path="model file") -> tuple:
    from ..io.measurement_file import model_file_settings
    from ..parameters import SESSION_KINDS

    if text is None:
        return model_file_settings(mf.raw, model_path)["per_session"] or ("world_base", "offsets")
    kinds = tuple(k.strip() for k in text.split(",") if k.strip())
    bad = [k for k in kinds if k not in SESSION_KINDS]
    if bad or not kinds:
        raise click.BadParameter(f"expected some of world_base, offsets, gains, got {text!r}",
                                 param_hint="--per-session")
    return kinds


def load_data(mf, measurements_path, points_path, quaternion_order, length_unit, angle_unit, model_path="model file"):
    """Pose or point measurements in SI, as the files and options say."""
    from ..identification import check_points
    from ..io.measurement_file import model_file_settings, read_measurements, read_points

    units = data_units(mf, length_unit, angle_unit)
    if points_path is not None:
        data = read_points(points_path, measurements_path, units, mf.model.readings, mf.model)
        try:
            check_points(data)
        except IdentificationError as exc:
            raise HexcalError(f"{points_path}: {exc}") from None
        return data
    order = quaternion_order or model_file_settings(mf.raw, model_path)["quaternion"]
    data = read_measurements(measurements_path, units, mf.model.readings, order, mf.model)
    if len(data) > 1 and len(set(data.sessions)) == len(data):
        raise HexcalError(f"{measurements_path}: column 'session' gives each of the {len(data)} poses its own session, "
                          "so no pose shares a world frame or leg offsets with another: is it a pose counter? A "
                          "session is one set-up (tracker placement, homing) of several poses")
    return data


def calibrator_settings(mf, sigma_position, sigma_orientation, sigma_point, sigma_leg, formulation, targets_route,
                        per_session, loss, model_path="model file", outlier_level=1e-3) -> dict:
    """Keyword settings of :class:`~hexcal.identification.Calibrator` from the options (SI)."""
    units = mf.units
    sp = DEFAULT_SIGMA_POSITION if sigma_position is None else sigma_position * units.length_scale
    so = DEFAULT_SIGMA_ORIENTATION if sigma_orientation is None else sigma_orientation * units.angle_scale
    spt = None if sigma_point is None else sigma_point * units.length_scale
    sl = 0.0 if sigma_leg is None else sigma_leg * units.length_scale
    for name, v in (("--sigma-position", sp), ("--sigma-orientation", so), ("--sigma-point", spt)):
        if v is not None and not v > 0:
            raise click.BadParameter("must be positive", param_hint=name)
    if not sl >= 0:
        raise click.BadParameter("must be zero or positive", param_hint="--sigma-leg")
    return {"sigma_position": sp, "sigma_orientation": so, "sigma_point": spt, "sigma_leg": sl,
            "formulation": formulation, "targets_route": targets_route, "per_session": per_session_kinds(mf, per_session, model_path),
            "loss": loss, "outlier_level": outlier_level}


def given_targets(mf, model_path, targets_path, data, points_path, length_unit=None) -> tuple[dict | None, str]:
    """Approximate (CAD) target positions in {D}, SI, and where they come from: the ``--targets``
    file (``target, x, y, z``), else the model file's ``[targets]`` table, else ``(None, "")``.
    Every given name must be a target of the point file and every target of it must be given."""
    from ..io.measurement_file import read_target_positions
    from ..io.model_file import read_targets
    from ..measurements import PointMeasurements

    if targets_path is not None:
        if not isinstance(data, PointMeasurements):
            raise click.BadParameter("target positions need point-target data (--points)", param_hint="--targets")
        given = read_target_positions(targets_path, data_units(mf, length_unit, None))
        source, key = str(targets_path), lambda k: f"target {k!r}"
    else:
        given = read_targets(mf, model_path)  # checked even where full poses leave it unused
        if given is None or not isinstance(data, PointMeasurements):
            return None, ""
        source, key = str(model_path), lambda k: f"[targets].{k}"
    extra = [k for k in given if k not in data.targets]
    if extra:
        raise HexcalError(f"{source}: {key(extra[0])}: no such target in {points_path} (its targets: "
                          f"{', '.join(data.targets[:8])}{', ...' if len(data.targets) > 8 else ''})")
    missing = [k for k in data.targets if k not in given]
    if missing:
        table = "" if targets_path is not None else "[targets]: "
        raise HexcalError(f"{source}: {table}no position for target {missing[0]!r} of {points_path}: give every "
                          "target's position, or none")
    return given, source


def prior_option(f):
    """``--prior FILE``: Gaussian priors on named parameters (a MAP fit)."""
    return click.option("--prior", "prior_path", type=click.Path(dir_okay=False, path_type=Path), default=None,
                        help="Prior file (TOML, the tolerance file's schema): Gaussian priors on named parameters, "
                             "for terms the data barely see (a MAP fit; see docs/model.md).")(f)


def load_prior(prior_path, mf, models, data, calibrator):
    """The :class:`~hexcal.identification.GaussianPrior` of ``--prior`` for fits of each of
    ``models`` (every key of the file must match a parameter of one of them), or None."""
    if prior_path is None:
        return None
    from ..identification.problem import parameter_spec
    from ..io.prior_file import read_prior

    return read_prior(prior_path, [parameter_spec(m, data, calibrator) for m in models], mf.units)
