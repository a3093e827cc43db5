"""The convention detective: which reading of a measurement file explains the data.

A measurement file leaves conventions open that no check of a single row can see: the order of a
quaternion's components, intrinsic or extrinsic Euler angles, the angle columns' order, degrees or
radians, and the length unit of the positions and of the leg readings. A wrong guess fits badly
(see :mod:`hexcal.quality`) but looks like noise. When a fit is not ok, :func:`detect` re-reads the
measured data (SI, as read) under each alternative the file leaves open, calibrates each on the
same nominal model and settings, and names an alternative whose fit is clearly better, with the
residuals it gives. It never changes the data the calibration used: the user decides.

Alternatives tried (``orientation`` is the file's orientation column set):

* ``"quaternion"``: the components shifted by one place (scalar first read as scalar last, and back);
* ``"euler"``: the other of intrinsic/extrinsic, the angle columns reversed, the other angle unit;
* positions, leg readings (length readings), or both, in each other length unit (m, mm, um, and
  inches, which hexcal does not read: such a file must be converted).

An alternative *explains the data* when its verdict is better than the fit's (failed < suspect <
ok) and its variance factor is at least :data:`IMPROVEMENT` times smaller: on clean data no
alternative can do better than the truth, so the detective stays quiet.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .errors import HexcalError
from .frames import make_transform
from .measurements import PoseMeasurements
from .quality import STATUSES, assess

__all__ = ["Finding", "detect", "looks_like_convention_problem", "IMPROVEMENT", "MAX_POSES", "MAX_ITER"]

IMPROVEMENT = 10.0  # the alternative's variance factor must be this many times smaller
MAX_POSES = 200  # at most this many poses (evenly spaced) are refitted per alternative
MAX_ITER = 10  # iterations per alternative: the right one converges in a few, the wrong ones need not
LENGTHS = {"m": 1.0, "mm": 1e-3, "um": 1e-6, "in": 0.0254}  # "in" only to recognise it


@dataclass(frozen=True)
class Finding:
    """An alternative reading that explains the data.

    ``change`` says what the file would have to mean ("the quaternions are w-first"), ``fix`` what
    to check or pass, ``quantity`` the residual named ("orientation"), ``before`` / ``after`` the RMS
    residuals of the fit as read and of the alternative's fit (SI), ``variance_factors`` both
    variance factors.
    """

    change: str
    fix: str
    quantity: str
    before: float
    after: float
    variance_factors: tuple

    def message(self, units) -> str:
        """One line, in the model file's ``units``."""
        if self.quantity == "orientation":
            b, a, unit = self.before / units.angle_scale, self.after / units.angle_scale, units.angle
        else:
            b, a, unit = self.before / units.length_scale, self.after / units.length_scale, units.length
        if not np.isfinite(self.before):  # the data as read could not be fitted
            return f"the fit works ({self.quantity} residuals {a:.3g} {unit}) if {self.change}: {self.fix}"
        return (f"the {self.quantity} residuals fall from {b:.3g} {unit} to {a:.3g} {unit} (variance factor "
                f"{self.variance_factors[0]:.3g} to {self.variance_factors[1]:.3g}) if {self.change}: {self.fix}")


def looks_like_convention_problem(cal) -> bool:
    """Whether the errors before the fit (after the closed-form frame alignment, when it ran) look
    like a convention problem: orientation errors near 180 degrees (RMS above 90)."""
    pre = cal.alignment_ if cal.alignment_ is not None else cal.residuals_before_
    return pre.orientation is not None and bool(pre.rms_orientation > np.pi / 2)


def _alternatives(data: PoseMeasurements, orientation: str, units, readings: str, quaternion: str | None,
                  angles: np.ndarray | None):
    """``(change, fix, data')`` for every reading of the file other than the one used; ``angles``
    are the Euler angles as written (file units), when known."""
    from scipy.spatial.transform import Rotation  # here: scipy.spatial is slow to import, and seldom needed

    R = data.poses[:, :3, :3]
    p = data.poses[:, :3, 3]

    def with_rotations(Rn):
        return replace(data, poses=make_transform(Rn, p))

    if orientation == "quaternion":
        q = Rotation.from_matrix(R).as_quat()  # x, y, z, w as read
        other = "wxyz" if quaternion == "xyzw" else "xyzw"
        shifted = np.roll(q, -1 if quaternion == "xyzw" else 1, axis=1)
        kind = "w-first (scalar first)" if quaternion == "xyzw" else "w-last (scalar last)"
        yield (f"the quaternions are {kind}", f"check --quaternion-order (or [units].quaternion) and the header's "
               f"column order: the values look like {other}", with_rotations(Rotation.from_quat(shifted).as_matrix()))
    if orientation == "euler":
        seq = units.euler
        # the values as written: a rotation gives them back only within (-180, 180] degrees
        angles = Rotation.from_matrix(R).as_euler(seq) if angles is None else angles * units.angle_scale
        swapped = seq.swapcase()
        kind = "intrinsic" if swapped.isupper() else "extrinsic"
        yield (f"the Euler angles are {kind} ({swapped!r} instead of {seq!r})", "check [units].euler",
               with_rotations(Rotation.from_euler(swapped, angles).as_matrix()))
        yield ("the angle columns are in reverse order (rz, ry, rx)", "check the column order of rx, ry, rz",
               with_rotations(Rotation.from_euler(seq, angles[:, ::-1]).as_matrix()))
        other = "rad" if units.angle == "deg" else "deg"
        factor = (180.0 / np.pi) if other == "rad" else (np.pi / 180.0)
        yield (f"the angles are in {other}", f"check [units].angle, --angle-unit or the header's unit "
               f"(e.g. 'rx [{other}]')", with_rotations(Rotation.from_euler(seq, angles * factor).as_matrix()))
    current = units.length_scale
    for name, scale in LENGTHS.items():
        if scale == current:
            continue
        f = scale / current
        where = "inches" if name == "in" else name
        fix = ("convert the file to m or mm (hexcal does not read inches)" if name == "in"
               else f"check --length-unit or the header's unit (e.g. 'x [{name}]')")
        yield f"the positions are in {where}", fix, replace(data, poses=make_transform(R, p * f))
        if readings == "length":
            yield f"the leg readings are in {where}", fix, replace(data, readings=data.readings * f)
            yield (f"the whole file is in {where}", fix,
                   replace(data, readings=data.readings * f, poses=make_transform(R, p * f)))


def _quantity(before, after) -> tuple[str, float, float]:
    """The measured residual (position or orientation; leg residuals when neither is finite) that
    falls the most, and its RMS values before (NaN without a fit as read) and after."""
    rows = [(name, getattr(before, attr) if before is not None else np.nan, getattr(after, attr))
            for name, attr in (("position", "rms_position"), ("orientation", "rms_orientation"))]
    rows = [r for r in rows if np.isfinite(r[2])] or [("leg", np.nan if before is None else before.rms_legs,
                                                       after.rms_legs)]
    return max(rows, key=lambda r: r[1] / r[2] if np.isfinite(r[1]) and r[2] > 0 else np.inf)


def detect(cal, data: PoseMeasurements, make_calibrator, model, units, *, orientation: str = "euler",
           readings: str = "length", quaternion: str | None = None, angles: np.ndarray | None = None) -> list[Finding]:
    """Alternatives that explain ``data`` better than the fitted ``cal``, best first (empty: none).

    ``cal`` is the fit as read, or None when the data could not be fitted at all (then any
    alternative that fits with a verdict better than failed is named). ``make_calibrator()``
    returns an unfitted calibrator with the user's settings; ``model`` is the nominal model;
    ``units`` the file's :class:`~hexcal.io.units.Units`; ``orientation`` the file's orientation
    columns (``"euler"``, ``"quaternion"`` or ``"matrix"``), ``quaternion`` its declared order,
    ``angles`` ``(N, 3)`` the Euler angles as written, in file units (without them they are
    recovered from the rotations, which fails for values beyond 180 degrees, e.g. degrees read
    as radians). Every fit uses the same at most :data:`MAX_POSES` poses.
    """
    if not isinstance(data, PoseMeasurements):
        return []
    pick = np.unique(np.linspace(0, len(data) - 1, min(len(data), MAX_POSES)).round().astype(int))
    subset = data.subset(pick)
    base = cal
    if cal is not None and len(pick) < len(data):
        try:
            base = make_calibrator().fit(model, subset)
        except HexcalError:
            base = None
    rank = STATUSES[::-1].index  # failed 0, suspect 1, ok 2
    base_status = rank(assess(base, units).status) if base is not None else 0
    vf0 = base.variance_factor_ if base is not None else np.inf
    found = []
    written = None if angles is None else np.asarray(angles, dtype=float)[pick]
    for change, fix, alt in _alternatives(subset, orientation, units, readings, quaternion, written):
        fitted = make_calibrator()
        fitted.max_iter = min(fitted.max_iter, MAX_ITER)
        try:
            fitted.fit(model, alt)
        except HexcalError:  # forward kinematics fails everywhere, too few poses left...
            continue
        vf = fitted.variance_factor_
        if base is not None and len(fitted.excluded_) > len(base.excluded_) or not np.isfinite(vf):
            continue
        if rank(assess(fitted, units).status) > base_status and not vf * IMPROVEMENT > vf0:
            quantity, b, a = _quantity(None if base is None else base.residuals_after_, fitted.residuals_after_)
            found.append(Finding(change, fix, quantity, b, a, (vf0, vf)))
    return sorted(found, key=lambda f: f.variance_factors[1])
