"""A finished calibration as the report sees it: ``result.json``, the calibrated model, the
nominal model and (when available) the measurements, with the numbers the figures need in SI.

Build it from a folder written by ``hexcal calibrate`` (:meth:`CalibrationRun.from_folder`) or
from a fitted :class:`~hexcal.identification.Calibrator` in memory
(:meth:`CalibrationRun.from_calibrator`); both go through the same ``result.json`` document.
"""

from __future__ import annotations

import functools
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import HexcalError, InputFileError
from ..frames import invert, twist_transform
from ..io.measurement_file import read_measurements
from ..io.model_file import read_model
from ..io.results import parameter_unit_scales, result_document
from ..io.units import Units
from ..kinematics import forward_kinematics
from ..measurements import PoseMeasurements
from ..model import Hexapod
from ..parameters import ParameterSpec
from ..workspace import Box

__all__ = ["CalibrationRun", "resolve_result"]


def resolve_result(path: Path) -> tuple[Path, Path]:
    """``(result.json, calibrated.toml)`` of a calibration folder or of a ``result.json`` path."""
    path = Path(path)
    result = path / "result.json" if path.is_dir() else path
    model = result.parent / "calibrated.toml"
    for p in (result, model):
        if not p.is_file():
            raise HexcalError(f"{p}: not found; expected the output folder of 'hexcal calibrate' "
                              "(calibrated.toml and result.json)")
    return result, model


@dataclass(frozen=True, eq=False)
class CalibrationRun:
    """Everything a report or accuracy map needs from one calibration.

    Attributes
    ----------
    document : dict
        The ``result.json`` content (model file units).
    model, nominal : Hexapod
        Calibrated and nominal models (SI). The nominal is the calibrated model with the
        identified correction taken off (exact for joints, offsets, gains and frames; the home
        pose is the calibrated one).
    units : Units
        The model file's units.
    spec : ParameterSpec
        The model parameters (frames, legs, gains) of the document.
    covariance : ndarray, shape (P, P)
        Covariance of those parameters, SI.
    measurements : PoseMeasurements or None
        The fitted poses (in the document's order), when known and when the fit used full poses.
    """

    document: dict
    model: Hexapod
    nominal: Hexapod
    units: Units
    spec: ParameterSpec
    covariance: np.ndarray
    measurements: PoseMeasurements | None = None

    # -- construction -----------------------------------------------------------------------
    @classmethod
    def from_document(cls, document: dict, model: Hexapod, units: Units, measurements=None, source="result.json",
                      measurement_source="the measurements"):
        names = [p["name"] for p in document["parameters"]]
        spec = ParameterSpec.for_model(model, gains="leg1.gain" in names)
        try:
            index = np.array([names.index(n) for n in spec.names])
        except ValueError as exc:
            raise InputFileError(source, f"parameter list lacks a model parameter ({exc})", key="parameters") from None
        params = [document["parameters"][i] for i in index]
        scale = parameter_unit_scales(spec.units, units)
        nominal_values = np.array([p["nominal"] for p in params], dtype=float) * scale
        estimate = np.array([p["estimate"] for p in params], dtype=float) * scale
        cov = np.asarray(document["covariance"], dtype=float)
        if cov.shape != (len(names), len(names)):
            raise InputFileError(source, f"covariance is {cov.shape}, expected ({len(names)}, {len(names)})",
                                 key="covariance")
        cov = cov[np.ix_(index, index)] * np.outer(scale, scale)
        nominal = _nominal(model, spec, nominal_values, estimate)
        if not isinstance(measurements, PoseMeasurements):
            measurements = None  # point targets carry no tool pose to draw or weigh
        if measurements is not None:
            ids = [r["id"] for r in document["residuals"]["after"]["per_pose"]]
            where = {i: k for k, i in enumerate(measurements.ids)}
            missing = [i for i in ids if i not in where]
            if missing:
                raise HexcalError(f"{measurement_source}: lacks pose ids fitted in {source}: {', '.join(missing[:5])}"
                                  + (f" and {len(missing) - 5} more" if len(missing) > 5 else ""))
            measurements = measurements.subset(np.array([where[i] for i in ids], dtype=int))
        return cls(document, model, nominal, units, spec, cov, measurements)

    @classmethod
    def from_calibrator(cls, cal, units: Units, data: PoseMeasurements | None = None,
                        verdict=None) -> "CalibrationRun":
        """From a fitted calibrator (and the data it was fitted on), with its fit-quality
        ``verdict`` (default: :func:`hexcal.quality.assess`)."""
        document = result_document(cal, units, cal.ids_, verdict=verdict)
        return cls.from_document(json.loads(json.dumps(document)), cal.model_, units, data)

    @classmethod
    def from_folder(cls, path, measurements: Path | None = None, length_unit: str | None = None,
                    angle_unit: str | None = None) -> "CalibrationRun":
        """From a calibration folder (or its ``result.json``); measurements default to
        ``measurements.csv`` beside it when that file exists, read in the model's units unless
        ``length_unit`` / ``angle_unit`` say otherwise."""
        result, model_path = resolve_result(Path(path))
        try:
            document = json.loads(result.read_text(encoding="utf-8"))
        except json.JSONDecodeError as exc:
            raise InputFileError(result, f"not valid JSON: {exc}") from None
        for key in ("parameters", "covariance", "history", "residuals", "singular_values", "rank"):
            if key not in document:
                raise InputFileError(result, "missing; is this a result.json of 'hexcal calibrate'?", key=key)
        mf = read_model(model_path)
        data_units = mf.units.with_overrides(length_unit, angle_unit)
        data = None
        if measurements is not None:
            data = read_measurements(measurements, data_units, mf.model.readings, model=mf.model)
        elif (result.parent / "measurements.csv").is_file():
            measurements = result.parent / "measurements.csv"
            try:
                data = read_measurements(measurements, data_units, mf.model.readings, model=mf.model)
            except InputFileError:
                data = None  # not a pose file: the report does without the measurements
        try:
            return cls.from_document(document, mf.model, mf.units, data, source=result, measurement_source=measurements)
        except (KeyError, TypeError, ValueError, IndexError) as exc:
            if isinstance(exc, HexcalError):
                raise
            raise InputFileError(result, f"malformed entry ({type(exc).__name__}: {exc}); is this a result.json of "
                                         "'hexcal calibrate'?") from None

    # -- derived quantities -----------------------------------------------------------------
    @property
    def sigma(self) -> tuple[float, float]:
        """Measurement standard deviations (position m, orientation rad) of the fit."""
        s = self.document["sigma"]
        return s["position"] * self.units.length_scale, s["orientation"] * self.units.angle_scale

    @property
    def fixed(self) -> np.ndarray:
        by_name = {p["name"]: p.get("fixed", False) for p in self.document["parameters"]}
        return np.array([bool(by_name[n]) for n in self.spec.names])

    def measured_platform(self) -> np.ndarray | None:
        """Platform poses ``T_A^B`` of the calibrated model at the fitted readings, or None."""
        if self.measurements is None:
            return None
        return measured_platform(self.model, self.measurements.readings, self.measurements.conditions)

    @functools.cached_property
    def measured_box(self) -> Box | None:
        """The box around home spanned by the measured poses (the region the calibration covers;
        :func:`measured_box`), or None without measurements or when no pose assembles."""
        if self.measurements is None:
            return None
        return measured_box(self.model, self.measurements.readings, self.measurements.conditions)

    def workspace_box(self) -> Box:
        """:attr:`measured_box`, or the default box (:meth:`hexcal.workspace.Box.default`) without it."""
        return Box.default(self.model) if self.measured_box is None else self.measured_box


def measured_platform(model: Hexapod, readings: np.ndarray, conditions=None) -> np.ndarray:
    """Platform poses ``T_A^B`` ``(K, 4, 4)`` of ``model`` at leg readings ``(N, 6)`` (the
    converged forward kinematics, under the poses' operating ``conditions``)."""
    fk = forward_kinematics(model, readings, conditions=conditions)
    return fk.platform[fk.converged]


def measured_box(model: Hexapod, readings: np.ndarray, conditions=None) -> Box | None:
    """The box around home spanned by the poses of ``model`` at the measured ``readings``, the
    region a calibration covers (None when no pose assembles)."""
    T = measured_platform(model, readings, conditions)
    return Box.spanned(model, T) if len(T) else None


def _nominal(model: Hexapod, spec: ParameterSpec, nominal_values: np.ndarray, estimate: np.ndarray) -> Hexapod:
    """Undo the identified correction ``estimate - nominal`` on the calibrated model."""
    sl = spec.slices()
    legs = nominal_values[sl["legs"]].reshape(6, 7)
    corr = estimate - nominal_values
    changes = {
        "leg_offsets": legs[:, 0],
        "platform_joints": legs[:, 1:4],
        "base_joints": legs[:, 4:7],
        "world_base": model.world_base @ invert(twist_transform(corr[sl["world_base"]])),
        "platform_tool": model.platform_tool @ invert(twist_transform(corr[sl["platform_tool"]])),
    }
    if "gains" in sl:
        changes["leg_gains"] = nominal_values[sl["gains"]]
    return model.replace(name=model.name.removesuffix("-calibrated"), **changes)

