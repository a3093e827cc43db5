"""The calibrated model as C: one source for ``export --format c-header`` and the LinuxCNC component.

:func:`c_model_source` writes ``static`` data and ``static inline`` functions, lengths in a machine
unit, that repeat hexcal's kinematics operation for operation, with every model term
(:attr:`hexcal.model.Hexapod.terms`) composed as :mod:`hexcal.model` and :mod:`hexcal.kinematics`
compose them:

* ``hexcal_inverse_kinematics``: ``T_A^B = (T_B^W)^-1 . T_D^W . E^-1 . (T_D^A)^-1`` (``E`` the tool
  terms' offset of {D}, ``hexcal_tool_correction``), ``L_i = |R a_i + t - b_i|``, then the leg model
  turns each strut length into the leg reading (the command);
* ``hexcal_forward_kinematics``: the leg model turns readings into strut lengths, then the Newton
  iteration of :mod:`hexcal.kinematics` (same LU with partial pivoting, same exponential-map update,
  same assembly-mode check) on ``T_A^B`` (with a pose-dependent term, a fixed point of such solves
  over the lengths at the last pose, which reaches the pose that hexcal's one coupled Newton
  iteration reaches, to rounding), and ``T_D^W = T_B^W . T_A^B . T_D^A . E``;
* ``hexcal_matrix_from_xyzabc`` / ``hexcal_xyzabc_from_matrix``: LinuxCNC's pose ``x y z a b c``
  (``R = Rz(c) Ry(b) Rx(a)``, degrees; scipy ``"xyz"``).

**The leg model** (``hexcal_strut_length``, ``hexcal_leg_reading``) and **the tool correction**
(``hexcal_tool_correction``) are where the terms live, as in :meth:`hexcal.model.Hexapod.actual_lengths`,
:meth:`~hexcal.model.Hexapod.readings_for` and :meth:`~hexcal.model.Hexapod.tool_correction`: the
reading of a length subtracts every leg term's correction, summed in the model's order; the length
of a reading adds the corrections that do not depend on the length (``hexcal_leg_stretch``, at the
platform pose: the axial leg compliance) to ``gain * reading + offset`` and solves
``L - sum of delta(L) = that`` by Newton's method for the length-dependent ones (the reading
nonlinearity, the thermal growth). Each term's C writer (:data:`TERM_C_SOURCES`) gives its data and
one function named after the term, by the kind of term (:class:`hexcal.terms.Term`):

* length-dependent leg term: ``double hexcal_NAME_delta(int i, double L, double *slope)``;
* other leg term: ``int hexcal_NAME_delta(const double P[4][4], double delta[6])`` (0 at a singular pose);
* tool term: ``void hexcal_NAME_twist(double xi[6])``, the twist ``[d; w]`` of ``E``.

**Inputs** (:class:`CInput`, :func:`c_inputs`): the per-pose operating conditions the terms read are
``static`` variables the caller sets before a kinematics call, in the units of the exported LinuxCNC
configuration: lengths in the machine unit, angles in degrees, temperatures in degC, forces in N and
moments in N times the machine unit. The LinuxCNC component makes them input pins. With the ranges
a calibration measured the conditions over (:class:`hexcal.terms.ConditionRanges`),
``int hexcal_conditions_state(void)`` says where the inputs lie: 0 inside, 1 outside (the terms
extrapolated), 2 far outside (:meth:`~hexcal.terms.ConditionRanges.far`: refuse, as ``compensate``
refuses such a row).

The model's own constants (``(T_B^W)^-1`` and ``(T_D^A)^-1`` included) are computed once by numpy
and written with 17 significant digits, so a header in metres holds hexcal's exact doubles.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..frames import invert
from ..kinematics import COUPLED_MAX_ITER, DEFAULT_MAX_ITER, DEFAULT_TOL
from ..model import Hexapod
from ..terms import CONDITION_COLUMNS, FORCE_COLUMNS, LOAD_COLUMNS, NEWTON_STEPS, TEMPERATURE_COLUMNS, ConditionRanges

__all__ = ["c_model_source", "c_double", "c_inputs", "condition_checks", "CInput", "TermC", "TERM_C_SOURCES", "FK_MAX_ERROR"]

FK_MAX_ERROR = 1e6  # m: a larger leg residual means the iteration diverged (as in hexcal.kinematics)
LEG_NUMBERS = tuple(str(i) for i in range(1, 7))


@dataclass(frozen=True)
class CInput:
    """An input of the C model: a ``static`` variable the caller sets before each kinematics call
    (an operating condition of the pose), and the component's input pin(s) for it.

    Attributes
    ----------
    variable : str
        The C variable: an array of ``len(elements)`` doubles, or a scalar when ``elements`` is empty.
    pin : str
        The component's pin name after ``NAME.``: ``NAME.PIN.ELEMENT`` per element, or ``NAME.PIN``.
    elements : tuple of str
        The pins' last part per array element (``"1"`` ... ``"6"``, ``"fx"`` ...), or ``()``.
    units : tuple of str
        The unit of each value (``"deg"``, ``"degC"``, ...; ``""`` for a flag), one per element (one
        for a scalar).
    what : str
        What it is and its default, in words.
    bit : bool
        A flag (a C ``int``, a HAL bit pin) instead of a number.
    columns : tuple of str
        The operating-condition column each value stands for (one per element, one for a scalar;
        ``()`` for a flag): what a calibration's measured ranges are checked against.
    used_if : str
        A C condition under which the values are used (``""``: always), e.g. the flag that says
        measured leg forces replace the statics.
    """

    variable: str
    pin: str
    elements: tuple
    units: tuple
    what: str
    bit: bool = False
    columns: tuple = ()
    used_if: str = ""


@dataclass(frozen=True)
class TermC:
    """A term's part of the C model: ``data`` (lines of defines, arrays and its :class:`CInput`
    variables), ``source`` (its function, named as the module docstring says) and ``inputs``."""

    data: list
    source: str
    inputs: tuple = ()


def c_double(v: float) -> str:
    """A double as a C literal that reads back to the same value (``HUGE_VAL`` for infinities)."""
    if math.isinf(v):
        return "HUGE_VAL" if v > 0 else "-HUGE_VAL"
    text = repr(float(v))
    return text if any(c in text for c in ".e") else text + ".0"


def _array(name: str, values: np.ndarray, comment: str, const: bool = True) -> str:
    values = np.asarray(values, dtype=float)
    dims = "".join(f"[{n}]" for n in values.shape)
    qualifier = "static const double" if const else "static double"
    if values.ndim == 2:
        body = ",\n".join("    {" + ", ".join(c_double(v) for v in row) + "}" for row in values)
        return f"/* {comment} */\n{qualifier} {name}{dims} = {{\n{body}\n}};\n"
    return f"/* {comment} */\n{qualifier} {name}{dims} = {{{', '.join(c_double(v) for v in values)}}};\n"


def _scaled_transform(T: np.ndarray, scale: float) -> np.ndarray:
    out = np.array(T, dtype=float)
    out[:3, 3] /= scale
    return out


_LINEAR_ALGEBRA = r"""
/* C = A . B for 4x4 transforms, summed in index order. */
static inline void hexcal_mul4(const double A[4][4], const double B[4][4], double C[4][4])
{
    for (int i = 0; i < 4; i++)
        for (int j = 0; j < 4; j++) {
            double s = 0.0;
            for (int k = 0; k < 4; k++)
                s += A[i][k] * B[k][j];
            C[i][j] = s;
        }
}

/* LU factorisation of a 6x6 matrix with partial pivoting, in place; 0 when a pivot is below 1e-14 of
 * the largest entry (a singular pose). */
static inline int hexcal_lu6(double M[6][6], int perm[6])
{
    double scale = 0.0;
    for (int i = 0; i < 6; i++) {
        perm[i] = i;
        for (int j = 0; j < 6; j++)
            scale = fmax(scale, fabs(M[i][j]));
    }
    if (scale == 0.0)
        return 0;
    for (int k = 0; k < 6; k++) {
        int p = k;
        for (int i = k + 1; i < 6; i++)
            if (fabs(M[i][k]) > fabs(M[p][k]))
                p = i;
        if (fabs(M[p][k]) <= 1e-14 * scale)
            return 0;
        if (p != k) {
            for (int j = 0; j < 6; j++) {
                double s = M[k][j];
                M[k][j] = M[p][j];
                M[p][j] = s;
            }
            int s = perm[k];
            perm[k] = perm[p];
            perm[p] = s;
        }
        for (int i = k + 1; i < 6; i++) {
            double f = M[i][k] / M[k][k];
            M[i][k] = f;
            for (int j = k + 1; j < 6; j++)
                M[i][j] -= f * M[k][j];
        }
    }
    return 1;
}

static inline void hexcal_lu6_solve(const double LU[6][6], const int perm[6], const double rhs[6], double out[6])
{
    for (int i = 0; i < 6; i++) {
        double s = rhs[perm[i]];
        for (int j = 0; j < i; j++)
            s -= LU[i][j] * out[j];
        out[i] = s;
    }
    for (int i = 5; i >= 0; i--) {
        double s = out[i];
        for (int j = i + 1; j < 6; j++)
            s -= LU[i][j] * out[j];
        out[i] = s / LU[i][i];
    }
}

static inline double hexcal_det_sign(const double LU[6][6], const int perm[6])
{
    double sign = 1.0;
    for (int i = 0; i < 6; i++)
        if (LU[i][i] < 0.0)
            sign = -sign;
    for (int i = 0; i < 6; i++)
        for (int j = i + 1; j < 6; j++)
            if (perm[i] > perm[j])
                sign = -sign;
    return sign;
}

/* Strut lengths L[6] (joint to joint, machine units) of the platform pose T_A^B = [R, t]. */
static inline void hexcal_platform_strut_lengths(const double P[4][4], double L[6])
{
    for (int i = 0; i < 6; i++) {
        const double *a = hexcal_platform_joints[i], *b = hexcal_base_joints[i];
        double l[3];
        for (int r = 0; r < 3; r++)
            l[r] = (P[r][0] * a[0] + P[r][1] * a[1] + P[r][2] * a[2]) + P[r][3] - b[r];
        L[i] = sqrt(l[0] * l[0] + l[1] * l[1] + l[2] * l[2]);
    }
}

/* The rigid transform X = [Rot(w), d] of a twist xi = [d; w] (w a rotation vector, rad), through the
 * unit quaternion as hexcal.frames.twist_transform (scipy) does. */
static inline void hexcal_twist_transform(const double xi[6], double X[4][4])
{
    const double th = sqrt(xi[3] * xi[3] + xi[4] * xi[4] + xi[5] * xi[5]);
    const double k = th <= 1e-3 ? 0.5 - th * th / 48.0 + th * th * th * th / 3840.0 : sin(th / 2.0) / th;
    const double x = k * xi[3], y = k * xi[4], z = k * xi[5], w = cos(th / 2.0);
    const double x2 = x * x, y2 = y * y, z2 = z * z, w2 = w * w;
    X[0][0] = x2 - y2 - z2 + w2;
    X[1][0] = 2.0 * (x * y + z * w);
    X[2][0] = 2.0 * (x * z - y * w);
    X[0][1] = 2.0 * (x * y - z * w);
    X[1][1] = -x2 + y2 - z2 + w2;
    X[2][1] = 2.0 * (y * z + x * w);
    X[0][2] = 2.0 * (x * z + y * w);
    X[1][2] = 2.0 * (y * z - x * w);
    X[2][2] = -x2 - y2 + z2 + w2;
    for (int r = 0; r < 3; r++) {
        X[r][3] = xi[r];
        X[3][r] = 0.0;
    }
    X[3][3] = 1.0;
}
"""

_KINEMATICS = r"""
/* The platform pose T_A^B = (T_B^W)^-1 . T_D^W . E^-1 . (T_D^A)^-1 of the tool pose T_D^W, E the offset
 * of hexcal_tool_correction (E^-1 = [R^T, -R^T d], as hexcal.frames.invert). */
static inline void hexcal_platform_of_tool(const double T_world_tool[4][4], const double E[4][4], double P[4][4])
{
    double Ei[4][4], TE[4][4], WT[4][4];
    const double (*T)[4] = T_world_tool;
    if (HEXCAL_TOOL_CORRECTED) {
        for (int r = 0; r < 3; r++) {
            for (int c = 0; c < 3; c++)
                Ei[r][c] = E[c][r];
            Ei[3][r] = 0.0;
        }
        for (int r = 0; r < 3; r++)
            Ei[r][3] = -(Ei[r][0] * E[0][3] + Ei[r][1] * E[1][3] + Ei[r][2] * E[2][3]);
        Ei[3][3] = 1.0;
        hexcal_mul4(T_world_tool, Ei, TE);
        T = TE;
    }
    hexcal_mul4(hexcal_base_world, T, WT);
    hexcal_mul4(WT, hexcal_tool_platform, P);
}

/* Leg readings (commands) that put the tool frame {D} at T_world_tool = T_D^W (row-major 4x4, lengths
 * in HEXCAL_LENGTH_UNIT) under the current inputs. All six readings are always computed, never
 * clipped; the return value is the number of legs outside their stroke limits (0: the pose is
 * reachable). */
static inline int hexcal_inverse_kinematics(const double T_world_tool[4][4], double readings[6])
{
    double E[4][4], P[4][4], L[6], stretch[6];
    int outside = 0;
    hexcal_tool_correction(E);
    hexcal_platform_of_tool(T_world_tool, E, P);
    hexcal_platform_strut_lengths(P, L);
    if (!hexcal_leg_stretch(P, stretch))
        for (int i = 0; i < 6; i++)
            stretch[i] = NAN; /* a singular pose carries no load: no command */
    for (int i = 0; i < 6; i++) {
        readings[i] = hexcal_leg_reading(i, L[i], stretch[i]);
        if (!(L[i] >= hexcal_leg_min[i] && L[i] <= hexcal_leg_max[i]))
            outside++;
    }
    return outside;
}

/* Failure codes of the forward kinematics. */
#define HEXCAL_FK_OK 0
#define HEXCAL_FK_DIVERGED (-2)  /* a leg residual above max_error, or not finite */
#define HEXCAL_FK_SINGULAR (-3)  /* singular kinematic Jacobian */
#define HEXCAL_FK_OTHER_MODE (-4) /* converged across a singularity, into another assembly mode */
#define HEXCAL_FK_NO_CONVERGENCE (-5) /* max_iter iterations without reaching tol */

/* Newton's method for the platform pose T_A^B = P (in: the starting guess, out: the solution) from
 * strut lengths L[6]; tol and max_error on the largest leg residual, machine units. Returns a
 * HEXCAL_FK_ code; *iterations and *residual receive the iterations run and the last largest residual. */
static inline int hexcal_platform_forward(const double lengths[6], double P[4][4], double tol, int max_iter,
                                          double max_error, int *iterations, double *residual)
{
    double M[6][6], f[6], dx[6], R[3][3], t[3];
    int perm[6], it = 0;
    double worst = HUGE_VAL, start_sign = 0.0;
    for (int r = 0; r < 3; r++) {
        for (int c = 0; c < 3; c++)
            R[r][c] = P[r][c];
        t[r] = P[r][3];
    }
    int code = HEXCAL_FK_NO_CONVERGENCE;
    while (it < max_iter) {
        it++;
        worst = 0.0;
        for (int i = 0; i < 6; i++) {
            const double *a = hexcal_platform_joints[i], *b = hexcal_base_joints[i];
            double ra0 = R[0][0] * a[0] + R[0][1] * a[1] + R[0][2] * a[2];
            double ra1 = R[1][0] * a[0] + R[1][1] * a[1] + R[1][2] * a[2];
            double ra2 = R[2][0] * a[0] + R[2][1] * a[1] + R[2][2] * a[2];
            double l0 = ra0 + t[0] - b[0], l1 = ra1 + t[1] - b[1], l2 = ra2 + t[2] - b[2];
            double L = sqrt(l0 * l0 + l1 * l1 + l2 * l2);
            double u0 = l0 / L, u1 = l1 / L, u2 = l2 / L;
            M[i][0] = u0;
            M[i][1] = u1;
            M[i][2] = u2;
            M[i][3] = ra1 * u2 - ra2 * u1;
            M[i][4] = ra2 * u0 - ra0 * u2;
            M[i][5] = ra0 * u1 - ra1 * u0;
            f[i] = lengths[i] - L;
            if (!(fabs(f[i]) <= worst))
                worst = fabs(f[i]);
        }
        if (!isfinite(worst) || worst > max_error) {
            code = HEXCAL_FK_DIVERGED;
            break;
        }
        if (!hexcal_lu6(M, perm)) {
            code = HEXCAL_FK_SINGULAR;
            break;
        }
        double sign = hexcal_det_sign(M, perm);
        if (start_sign == 0.0)
            start_sign = sign;
        if (worst <= tol && sign != start_sign) {
            code = HEXCAL_FK_OTHER_MODE;
            break;
        }
        hexcal_lu6_solve(M, perm, f, dx);
        t[0] += dx[0];
        t[1] += dx[1];
        t[2] += dx[2];
        /* R <- exp([w]x) R, by Rodrigues' formula */
        double w0 = dx[3], w1 = dx[4], w2 = dx[5];
        double th = sqrt(w0 * w0 + w1 * w1 + w2 * w2);
        if (th > 0.0) {
            double k0 = w0 / th, k1 = w1 / th, k2 = w2 / th;
            double s = sin(th), c = cos(th);
            double v = 1.0 - c;
            double e00 = c + k0 * k0 * v, e01 = k0 * k1 * v - k2 * s, e02 = k0 * k2 * v + k1 * s;
            double e10 = k1 * k0 * v + k2 * s, e11 = c + k1 * k1 * v, e12 = k1 * k2 * v - k0 * s;
            double e20 = k2 * k0 * v - k1 * s, e21 = k2 * k1 * v + k0 * s, e22 = c + k2 * k2 * v;
            for (int j = 0; j < 3; j++) {
                double r0 = R[0][j], r1 = R[1][j], r2 = R[2][j];
                R[0][j] = e00 * r0 + e01 * r1 + e02 * r2;
                R[1][j] = e10 * r0 + e11 * r1 + e12 * r2;
                R[2][j] = e20 * r0 + e21 * r1 + e22 * r2;
            }
        }
        if (worst <= tol) {
            code = HEXCAL_FK_OK; /* the step just applied polishes the solution to rounding level */
            break;
        }
    }
    *iterations = it;
    *residual = worst;
    if (code != HEXCAL_FK_OK)
        return code;
    for (int r = 0; r < 3; r++) {
        for (int c = 0; c < 3; c++)
            P[r][c] = R[r][c];
        P[r][3] = t[r];
        P[3][r] = 0.0;
    }
    P[3][3] = 1.0;
    return HEXCAL_FK_OK;
}

/* T_D^W = T_B^W . P . T_D^A, summed as hexcal.kinematics does. */
static inline void hexcal_world_tool_from_platform(const double P[4][4], double T[4][4])
{
    for (int i = 0; i < 4; i++)
        for (int j = 0; j < 4; j++) {
            double s = 0.0;
            for (int k = 0; k < 4; k++) {
                double wp = 0.0;
                for (int m = 0; m < 4; m++)
                    wp += hexcal_world_base[i][m] * P[m][k];
                s += wp * hexcal_platform_tool[k][j];
            }
            T[i][j] = s;
        }
}

/* Strut lengths (machine units) of the leg readings at the platform pose P (the pose-dependent
 * corrections are taken there); 0 at a singular pose. */
static inline int hexcal_strut_lengths_at(const double readings[6], const double P[4][4], double lengths[6])
{
    double stretch[6];
    if (!hexcal_leg_stretch(P, stretch))
        return 0;
    for (int i = 0; i < 6; i++)
        lengths[i] = hexcal_strut_length(i, readings[i], stretch[i]);
    return 1;
}

/* The pose-dependent terms' fixed point (hexcal.kinematics solves the same equations by one coupled
 * Newton iteration; both reach the same pose, to rounding): from the solution P of the lengths at
 * the starting guess, solve again for the lengths at the last solution (starting there) until they
 * differ by no more than tol from the strut lengths of that solution; *residual is the larger of the
 * Newton residual and that change. */
static inline int hexcal_coupled_forward(const double readings[6], double P[4][4], double tol, int max_iter,
                                         double max_error, int *iterations, double *residual)
{
    for (int n = 0; n < HEXCAL_STRETCH_MAX_ITER; n++) {
        double lengths[6], before[6], change = 0.0;
        int it;
        if (!hexcal_strut_lengths_at(readings, P, lengths))
            return HEXCAL_FK_SINGULAR;
        hexcal_platform_strut_lengths(P, before);
        int code = hexcal_platform_forward(lengths, P, tol, max_iter, max_error, &it, residual);
        *iterations += it;
        if (code != HEXCAL_FK_OK)
            return code;
        for (int i = 0; i < 6; i++)
            change = fmax(change, fabs(lengths[i] - before[i]));
        *residual = fmax(*residual, change);
        if (change <= tol)
            return HEXCAL_FK_OK;
    }
    return HEXCAL_FK_NO_CONVERGENCE;
}

/* Tool pose T_D^W (out) from leg readings under the current inputs, starting Newton's method at the
 * tool pose T_seed (a previous solution, or HEXCAL_HOME_WORLD_TOOL); tol, max_iter, max_error as for
 * hexcal_platform_forward (HEXCAL_FK_TOL, HEXCAL_FK_MAX_ITER, HEXCAL_FK_MAX_ERROR: hexcal's defaults).
 * Returns a HEXCAL_FK_ code; T_world_tool is written only on success. */
static inline int hexcal_forward_kinematics(const double readings[6], const double T_seed[4][4],
                                            double T_world_tool[4][4], double tol, int max_iter,
                                            double max_error, int *iterations, double *residual)
{
    double E[4][4], P[4][4], lengths[6], T[4][4];
    hexcal_tool_correction(E);
    hexcal_platform_of_tool(T_seed, E, P);
    *iterations = 0;
    *residual = HUGE_VAL;
    if (!hexcal_strut_lengths_at(readings, P, lengths))
        return HEXCAL_FK_SINGULAR;
    int code = hexcal_platform_forward(lengths, P, tol, max_iter, max_error, iterations, residual);
    if (HEXCAL_POSE_DEPENDENT && code == HEXCAL_FK_OK)
        code = hexcal_coupled_forward(readings, P, tol, max_iter, max_error, iterations, residual);
    if (code != HEXCAL_FK_OK)
        return code;
    if (HEXCAL_TOOL_CORRECTED) {
        hexcal_world_tool_from_platform(P, T);
        hexcal_mul4(T, E, T_world_tool); /* T_D^W = T_B^W T_A^B T_D^A E */
    } else {
        hexcal_world_tool_from_platform(P, T_world_tool);
    }
    return HEXCAL_FK_OK;
}

/* LinuxCNC's pose: T from x y z (machine units) and a b c (degrees), R = Rz(c) Ry(b) Rx(a). */
static inline void hexcal_matrix_from_xyzabc(const double pose[6], double T[4][4])
{
    const double d = 3.14159265358979323846 / 180.0;
    double sa = sin(pose[3] * d), ca = cos(pose[3] * d);
    double sb = sin(pose[4] * d), cb = cos(pose[4] * d);
    double sc = sin(pose[5] * d), cc = cos(pose[5] * d);
    T[0][0] = cc * cb;
    T[0][1] = cc * sb * sa - sc * ca;
    T[0][2] = cc * sb * ca + sc * sa;
    T[1][0] = sc * cb;
    T[1][1] = sc * sb * sa + cc * ca;
    T[1][2] = sc * sb * ca - cc * sa;
    T[2][0] = -sb;
    T[2][1] = cb * sa;
    T[2][2] = cb * ca;
    for (int r = 0; r < 3; r++) {
        T[r][3] = pose[r];
        T[3][r] = 0.0;
    }
    T[3][3] = 1.0;
}

/* The inverse of hexcal_matrix_from_xyzabc, with b in [-90, 90] degrees; each angle is taken within
 * 180 degrees of the same angle of near[6] (a previous pose), so angles stay continuous. */
static inline void hexcal_xyzabc_from_matrix(const double T[4][4], const double near[6], double pose[6])
{
    const double d = 180.0 / 3.14159265358979323846;
    double abc[3];
    abc[1] = atan2(-T[2][0], sqrt(T[0][0] * T[0][0] + T[1][0] * T[1][0])) * d;
    if (sqrt(T[0][0] * T[0][0] + T[1][0] * T[1][0]) > 1e-12) {
        abc[0] = atan2(T[2][1], T[2][2]) * d;
        abc[2] = atan2(T[1][0], T[0][0]) * d;
    } else { /* b = +-90: only a -+ c is defined; keep c */
        abc[2] = near[5];
        double cc = cos(near[5] / d), sc = sin(near[5] / d);
        double a_c = atan2(sc * T[0][2] - cc * T[1][2], cc * T[1][1] - sc * T[0][1]) * d;
        abc[0] = a_c;
    }
    for (int r = 0; r < 3; r++) {
        pose[r] = T[r][3];
        pose[3 + r] = abc[r] + 360.0 * round((near[3 + r] - abc[r]) / 360.0);
    }
}
"""


def c_model_source(model: Hexapod, unit_scale: float, unit: str, ranges: ConditionRanges | None = None) -> str:
    """Data and functions of the model (no include guard), lengths in machine units of
    ``unit_scale`` metres (``unit`` names them), with ``hexcal_conditions_state`` when the measured
    ``ranges`` of the conditions are given. Needs ``<math.h>``."""
    s = unit_scale
    lmin = np.full(6, -np.inf) if model.leg_min is None else model.leg_min / s
    lmax = np.full(6, np.inf) if model.leg_max is None else model.leg_max / s
    gains = np.ones(6) if model.readings == "length" else model.leg_gains / s
    home_tool = model.world_base @ model.home @ model.platform_tool
    terms = _term_sources(model, s, unit)
    parts = [
        f'#define HEXCAL_LENGTH_UNIT "{unit}"',
        f"#define HEXCAL_FK_TOL {c_double(DEFAULT_TOL / s)} /* hexcal's default, {unit} */",
        f"#define HEXCAL_FK_MAX_ITER {DEFAULT_MAX_ITER}",
        f"#define HEXCAL_FK_MAX_ERROR {c_double(FK_MAX_ERROR / s)} /* {unit} */",
        f"#define HEXCAL_STRETCH_MAX_ITER {COUPLED_MAX_ITER} /* rounds of the pose-dependent terms' fixed point */",
        f"#define HEXCAL_POSE_DEPENDENT {int(model.pose_dependent)} /* a leg term depends on the platform pose */",
        f"#define HEXCAL_TOOL_CORRECTED {int(any(t.acts_on_tool for t in model.terms))} /* a term offsets {{D}} */",
        "",
        _inputs_comment([i for t in terms.values() for i in t.inputs]),
        _array("hexcal_base_joints", model.base_joints / s, f"b_i in the base frame {{B}}, {unit}"),
        _array("hexcal_platform_joints", model.platform_joints / s, f"a_i in the platform frame {{A}}, {unit}"),
        _array("hexcal_leg_offsets", model.leg_offsets / s, f"leg offsets: L = gain * reading + offset, {unit}"),
        _array("hexcal_leg_gains", gains, f"{unit} per reading unit (1 for length readings)"),
        _array("hexcal_leg_min", lmin, f"stroke limits on L, {unit} (HUGE_VAL: none)"),
        _array("hexcal_leg_max", lmax, "upper stroke limits on L"),
        _array("hexcal_world_base", _scaled_transform(model.world_base, s), f"T_B^W, {unit}"),
        _array("hexcal_platform_tool", _scaled_transform(model.platform_tool, s), f"T_D^A, {unit}"),
        _array("hexcal_base_world", _scaled_transform(invert(model.world_base), s), f"(T_B^W)^-1, {unit}"),
        _array("hexcal_tool_platform", _scaled_transform(invert(model.platform_tool), s), f"(T_D^A)^-1, {unit}"),
        _array("hexcal_home_platform", _scaled_transform(model.home, s), f"home pose T_A^B, {unit}"),
        _array("hexcal_home_world_tool", _scaled_transform(home_tool, s), f"the tool pose T_D^W at home, {unit}"),
    ]
    for term in terms.values():
        parts += term.data
    parts.append(_LINEAR_ALGEBRA)
    parts += [term.source for term in terms.values()]
    parts += [_leg_model(model), _tool_correction(model), _KINEMATICS]
    checks = [] if ranges is None else condition_checks([i for t in terms.values() for i in t.inputs], ranges, s)
    if checks:  # the rule of the component's pins and the header's comment too
        parts.append(_conditions_state(checks))
    return "\n".join(parts)


def condition_checks(inputs, ranges: ConditionRanges, s: float) -> list[tuple[str, str, str, str, float, float, float]]:
    """``(C value, used_if, column, unit, low, high, far)`` of every input value that has a measured
    range (:meth:`~hexcal.terms.ConditionRanges.range_of`), in the input's C unit (machine units of
    ``s`` m)."""
    out = []
    for i in inputs:
        for k, column in enumerate(i.columns):
            if (r := ranges.range_of(column)) is None:
                continue
            per = _INPUT_UNITS[CONDITION_COLUMNS[column]][1](s)  # SI per C unit
            value = f"{i.variable}[{k}]" if i.elements else i.variable
            out.append((value, i.used_if, column, i.units[k], r[0] / per, r[1] / per, ranges.far(column) / per))
    return out


def _conditions_state(checks) -> str:
    """``hexcal_conditions_state``: the inputs against the measured ranges of
    :func:`condition_checks` (NaN is far outside)."""
    lines = []
    for value, used_if, column, _, low, high, far in checks:
        check = f"hexcal_range_state({value}, {c_double(low)}, {c_double(high)}, {c_double(far)}, &state);"
        lines.append(f"    {'if (' + used_if + ') ' if used_if else ''}{check}  /* {column} */")
    return (_RANGE_STATE + "#define HEXCAL_CONDITIONS_CHECKED 1\nstatic int hexcal_conditions_state(void)\n{\n    int state = 0;\n"
            + "\n".join(lines) + "\n    return state;\n}\n")


_RANGE_STATE = """/* The operating conditions against the ranges the calibration measured them over: 0 inside, 1 outside
 * (the terms are extrapolated there), 2 far outside (more than `far` beyond the range, or not a number:
 * a unit or wiring mix-up rather than an operating point; refuse to command the machine there). */
static void hexcal_range_state(double v, double low, double high, double far, int *state)
{
    int s = !(v >= low - far && v <= high + far) ? 2 : (v < low || v > high);
    if (s > *state) *state = s;
}

"""


def _term_sources(model: Hexapod, s: float, unit: str) -> dict:
    """``{term name: TermC}`` of the model's terms, in its order."""
    out = {}
    for term in model.terms:
        if term.name not in TERM_C_SOURCES:
            raise ValueError(f"the C reference code cannot carry the model's [terms.{term.name}]: "
                             "export --format json, which carries it")
        out[term.name] = TERM_C_SOURCES[term.name](term, model, s, unit)
    return out


def c_inputs(model: Hexapod, unit: str = "mm") -> tuple:
    """The :class:`CInput` of the model's terms, in the model's order (lengths in machine ``unit``)."""
    return tuple(i for t in _term_sources(model, 1.0, unit).values() for i in t.inputs)


def _inputs_comment(inputs) -> str:
    """The comment that lists the inputs the caller sets."""
    if not inputs:
        return "/* Inputs: none (no model term reads an operating condition). */\n"
    rows = []
    for i in inputs:
        size = f"[{len(i.elements)}]" if i.elements else ""
        unit = f", {', '.join(dict.fromkeys(i.units))}" if any(i.units) else ""
        rows.append(f" *   {'int' if i.bit else 'double'} {i.variable}{size}{unit}: {i.what}")
    return ("/* Inputs: the operating conditions of the pose, which the caller sets before each kinematics call\n"
            " * (angles in degrees, temperatures in degC, forces in N, moments in N times HEXCAL_LENGTH_UNIT):\n"
            + "\n".join(rows) + "\n */\n")


def _leg_model(model: Hexapod) -> str:
    """``hexcal_leg_stretch``, ``hexcal_strut_length`` and ``hexcal_leg_reading`` of the model's leg
    terms, summed in the model's order as :meth:`hexcal.model.Hexapod.readings_for` and
    :meth:`~hexcal.model.Hexapod.actual_lengths` sum them."""
    legs = model.leg_terms
    fixed = [t for t in legs if not t.length_dependent]
    moving = [t for t in legs if t.length_dependent]
    stretch = "".join(f"    if (!hexcal_{t.name}_delta(P, d))\n        return 0;\n"
                      "    for (int i = 0; i < 6; i++)\n        stretch[i] += d[i];\n" for t in fixed)
    parts = [
        "/* The leg model: the model's leg terms, summed in the model's order as hexcal does. */\n",
        "/* The corrections that do not depend on the leg length (machine units), summed, at the platform pose\n"
        " * P = T_A^B; 0 at a singular pose. */\n"
        "static inline int hexcal_leg_stretch(const double P[4][4], double stretch[6])\n{\n"
        + ("    double d[6];\n" if fixed else "    (void)P;\n")
        + "    for (int i = 0; i < 6; i++)\n        stretch[i] = 0.0;\n" + stretch + "    return 1;\n}\n",
    ]
    if moving:
        calls = "".join(f"    d += hexcal_{t.name}_delta(i, L, &si);\n    s += si;\n" for t in moving)
        parts.append(
            "/* The length-dependent corrections of leg i at length L, summed, and their slopes d delta / d L. */\n"
            "static inline double hexcal_leg_delta(int i, double L, double *slope)\n{\n"
            f"    double d = 0.0, s = 0.0, si;\n{calls}    *slope = s;\n    return d;\n}}\n")
    solve = ("    double L = linear, slope;\n"
             f"    for (int n = 0; n < {NEWTON_STEPS}; n++) {{ /* Newton on L - delta(L) = linear */\n"
             "        const double f = L - hexcal_leg_delta(i, L, &slope) - linear;\n"
             "        L = L - f / (1.0 - slope);\n"
             "        if (fabs(f) <= 1e-15 * fmax(1.0, fabs(L)))\n            break;\n    }\n    return L;\n"
             if moving else "    return linear;\n")
    parts.append(
        "/* Joint-to-joint strut length L (machine units) of the reading q of leg i; stretch is its\n"
        " * hexcal_leg_stretch at the pose. */\n"
        "static inline double hexcal_strut_length(int i, double q, double stretch)\n{\n"
        "    const double linear = hexcal_leg_gains[i] * q + hexcal_leg_offsets[i] + stretch;\n" + solve + "}\n")
    sums = "".join(f"    d += hexcal_{t.name}_delta(i, L, &s);\n" if t.length_dependent else
                   ("    d += stretch;\n" if t is fixed[0] else "") for t in legs)
    parts.append(
        "/* The reading of leg i at strut length L (machine units): every leg term's correction removed. */\n"
        "static inline double hexcal_leg_reading(int i, double L, double stretch)\n{\n"
        + (f"    double d = 0.0, s;\n{sums}    (void)s;\n" if moving else f"    double d = 0.0;\n{sums}")
        + ("" if fixed else "    (void)stretch;\n")
        + "    return (L - d - hexcal_leg_offsets[i]) / hexcal_leg_gains[i];\n}\n")
    return "\n".join(parts)


def _tool_correction(model: Hexapod) -> str:
    """``hexcal_tool_correction``: the product of the tool terms' offsets, in the model's order
    (:meth:`hexcal.model.Hexapod.tool_correction`)."""
    tool = [t for t in model.terms if t.acts_on_tool]
    steps = "".join(f"    hexcal_{t.name}_twist(xi);\n    hexcal_twist_transform(xi, X);\n"
                    "    hexcal_mul4(E, X, M);\n    for (int r = 0; r < 4; r++)\n"
                    "        for (int c = 0; c < 4; c++)\n            E[r][c] = M[r][c];\n" for t in tool)
    return ("/* The offset E of the tool frame {D} under the current inputs (T_D^W = T_B^W T_A^B T_D^A E): the\n"
            " * product of the tool terms' offsets; the identity without one. */\n"
            "static inline void hexcal_tool_correction(double E[4][4])\n{\n"
            + ("    double xi[6], X[4][4], M[4][4];\n" if tool else "")
            + "    for (int r = 0; r < 4; r++)\n        for (int c = 0; c < 4; c++)\n"
            "            E[r][c] = r == c ? 1.0 : 0.0;\n" + steps + "}\n")


# -- the terms' C writers -------------------------------------------------------------------------
_NONLINEARITY = """/* Reading nonlinearity of leg i at length L: delta_i(L) = sum_{k=2..K} c_ik x^k,
 * x = (L - centre_i) / scale, and its slope. */
static inline double hexcal_nonlinearity_delta(int i, double L, double *slope)
{
    const double x = (L - hexcal_leg_nl_centre[i]) / HEXCAL_LEG_NL_SCALE;
    double xk = x, d = 0.0, s = 0.0;
    for (int k = 2; k <= HEXCAL_LEG_NL_ORDER; k++) {
        s += k * xk * hexcal_leg_nl[i][k - 2];
        xk *= x;
        d += xk * hexcal_leg_nl[i][k - 2];
    }
    *slope = s / HEXCAL_LEG_NL_SCALE;
    return d;
}
"""


def nonlinearity_c_source(nl, model, s: float, unit: str) -> TermC:
    """:class:`hexcal.terms.ReadingNonlinearity` in machine units of ``s`` m."""
    return TermC([
        f"#define HEXCAL_LEG_NL_ORDER {nl.order}",
        f"#define HEXCAL_LEG_NL_SCALE {c_double(nl.scale / s)} /* {unit} */",
        _array("hexcal_leg_nl", nl.coefficients / s, f"reading nonlinearity c_ik, k = 2..K, {unit}"),
        _array("hexcal_leg_nl_centre", nl.centre / s, f"length where x = 0, {unit}"),
    ], _NONLINEARITY)


_THERMAL = """/* Thermal growth of leg i at length L: delta_i = alpha_i L (T_i - T_ref), T_i = hexcal_leg_temperature[i],
 * and its slope alpha_i (T_i - T_ref). */
static inline double hexcal_thermal_delta(int i, double L, double *slope)
{
    const double excess = hexcal_leg_temperature[i] - HEXCAL_THERMAL_REFERENCE;
    *slope = hexcal_leg_expansion[i] * excess;
    return L * excess * hexcal_leg_expansion[i];
}
"""


def thermal_c_source(term, model, s: float, unit: str) -> TermC:
    """:class:`hexcal.terms.ThermalGrowth`: the leg temperatures are an input (degC, default ``T_ref``)."""
    temperature = CInput("hexcal_leg_temperature", "temperature", LEG_NUMBERS, ("degC",) * 6,
                         f"temperature of each leg (columns t1..t6, or temperature for all six), default "
                         f"T_ref = {term.reference:g}", columns=TEMPERATURE_COLUMNS[1:])
    return TermC([
        f"#define HEXCAL_THERMAL_REFERENCE {c_double(term.reference)} /* degC */",
        _array("hexcal_leg_expansion", term.coefficients[:, 0], "thermal expansion alpha_i, 1/K"),
        _array("hexcal_leg_temperature", np.full(6, term.reference), "input: leg temperatures, degC", const=False),
    ], _THERMAL, (temperature,))


_COMPLIANCE = """/* Axial leg compliance: the stretch c_i F_i of each leg (machine units) at the platform pose
 * P = T_A^B. F is hexcal_leg_force when hexcal_leg_force_measured is set, else F = M^-T w, the axial leg
 * forces (N, tension positive) that carry the wrench w on the platform (about the origin of {A}, axes of
 * {B}) of the payload and of hexcal_extra_load, M the kinematic Jacobian (rows [u_i, (R a_i) x u_i]).
 * Returns 0 at a singular pose. */
static inline int hexcal_compliance_delta(const double P[4][4], double delta[6])
{
    double MT[6][6], w[6], F[6], rc[3], rd[3], fl[3], ml[3], f[3];
    int perm[6];
    if (hexcal_leg_force_measured) {
        for (int i = 0; i < 6; i++)
            delta[i] = hexcal_leg_force[i] * hexcal_leg_compliance[i];
        return 1;
    }
    for (int i = 0; i < 6; i++) {
        const double *a = hexcal_platform_joints[i], *b = hexcal_base_joints[i];
        double ra[3], l[3];
        for (int r = 0; r < 3; r++) {
            ra[r] = P[r][0] * a[0] + P[r][1] * a[1] + P[r][2] * a[2];
            l[r] = ra[r] + P[r][3] - b[r];
        }
        double L = sqrt(l[0] * l[0] + l[1] * l[1] + l[2] * l[2]);
        double u0 = l[0] / L, u1 = l[1] / L, u2 = l[2] / L;
        MT[0][i] = u0;
        MT[1][i] = u1;
        MT[2][i] = u2;
        MT[3][i] = ra[1] * u2 - ra[2] * u1;
        MT[4][i] = ra[2] * u0 - ra[0] * u2;
        MT[5][i] = ra[0] * u1 - ra[1] * u0;
    }
    for (int r = 0; r < 3; r++) { /* points relative to the origin of {A}, loads in {B} */
        rc[r] = P[r][0] * hexcal_payload_centre[0] + P[r][1] * hexcal_payload_centre[1] + P[r][2] * hexcal_payload_centre[2];
        rd[r] = P[r][0] * hexcal_platform_tool[0][3] + P[r][1] * hexcal_platform_tool[1][3] + P[r][2] * hexcal_platform_tool[2][3];
        fl[r] = hexcal_world_base[0][r] * hexcal_extra_load[0] + hexcal_world_base[1][r] * hexcal_extra_load[1]
              + hexcal_world_base[2][r] * hexcal_extra_load[2];
        ml[r] = hexcal_world_base[0][r] * hexcal_extra_load[3] + hexcal_world_base[1][r] * hexcal_extra_load[4]
              + hexcal_world_base[2][r] * hexcal_extra_load[5];
        f[r] = hexcal_payload_weight[r];
    }
    for (int r = 0; r < 3; r++) {
        int r1 = (r + 1) % 3, r2 = (r + 2) % 3;
        w[r] = f[r] + fl[r];
        w[3 + r] = (rc[r1] * f[r2] - rc[r2] * f[r1]) + (rd[r1] * fl[r2] - rd[r2] * fl[r1]) + ml[r];
    }
    if (!hexcal_lu6(MT, perm))
        return 0;
    hexcal_lu6_solve(MT, perm, w, F);
    for (int i = 0; i < 6; i++)
        delta[i] = F[i] * hexcal_leg_compliance[i];
    return 1;
}
"""


def compliance_c_source(term, model, s: float, unit: str) -> TermC:
    """:class:`hexcal.terms.LegCompliance` in machine units of ``s`` m: the payload's weight in {B} (N)
    and centre of mass in {A}, the compliances in machine units per N; the extra load and the
    measured leg forces are inputs (N, N times the machine unit)."""
    V = model.platform_tool
    weight = term.mass * (model.world_base[:3, :3].T @ term.gravity)
    inputs = (
        CInput("hexcal_extra_load", "load", LOAD_COLUMNS, ("N",) * 3 + (f"N*{unit}",) * 3,
               f"extra load on {{D}} (columns {' '.join(LOAD_COLUMNS)}): force fx fy fz (N) and moment mx my mz "
               f"(N*{unit}) in {{W}}, about the origin of {{D}}; default 0, the payload only", columns=LOAD_COLUMNS),
        CInput("hexcal_leg_force", "leg-force", LEG_NUMBERS, ("N",) * 6,
               f"measured axial leg forces (columns {'..'.join(FORCE_COLUMNS[::5])}), tension positive; default 0",
               columns=FORCE_COLUMNS, used_if="hexcal_leg_force_measured"),
        CInput("hexcal_leg_force_measured", "leg-force.measured", (), ("",),
               "1: the measured leg forces (load cells) replace the statics, 0 (default): the statics", bit=True),
    )
    return TermC([
        _array("hexcal_leg_compliance", term.coefficients[:, 0] / s, f"axial leg compliance c_i, {unit}/N"),
        _array("hexcal_payload_weight", weight, "payload weight m g in {B}, N"),
        _array("hexcal_payload_centre", (V[:3, :3] @ term.centre_of_mass + V[:3, 3]) / s,
               f"payload centre of mass in {{A}}, {unit}"),
        _array("hexcal_extra_load", np.zeros(6), f"input: extra load, N and N*{unit}", const=False),
        _array("hexcal_leg_force", np.zeros(6), "input: measured leg forces, N", const=False),
        "/* input: 1 when hexcal_leg_force holds the legs' forces */\nstatic int hexcal_leg_force_measured = 0;\n",
    ], _COMPLIANCE, inputs)


_POSE_CORRECTION = """/* The twist xi = [d; w] (machine units, rad) of the pose correction's offset of {D}: xi = C m(x),
 * m the monomials of x_j = (condition_j - reference_j) / scale_j. */
static inline void hexcal_pose_correction_twist(double xi[6])
{
    const double condition[HEXCAL_PC_VARIABLES] = {%s};
    double x[HEXCAL_PC_VARIABLES], m[HEXCAL_PC_MONOMIALS];
    for (int j = 0; j < HEXCAL_PC_VARIABLES; j++)
        x[j] = (condition[j] - hexcal_pc_reference[j]) / hexcal_pc_scale[j];
    for (int k = 0; k < HEXCAL_PC_MONOMIALS; k++) {
        double p = 1.0;
        for (int j = 0; j < HEXCAL_PC_VARIABLES; j++) {
            double xe = 1.0; /* x_j^e as numpy's power: x_j, x_j * x_j, ... */
            for (int e = 0; e < hexcal_pc_exponents[k][j]; e++)
                xe *= x[j];
            p *= xe;
        }
        m[k] = p;
    }
    for (int r = 0; r < 6; r++) {
        double s = 0.0;
        for (int k = 0; k < HEXCAL_PC_MONOMIALS; k++)
            s += hexcal_pc_coefficients[r][k] * m[k];
        xi[r] = s;
    }
}
"""

# SI per input unit of an operating condition, by kind (a moment's is that of N times the machine unit)
_INPUT_UNITS = {"angle": ("deg", lambda s: math.pi / 180), "temperature": ("degC", lambda s: 1.0),
                "force": ("N", lambda s: 1.0), "moment": ("N*{unit}", lambda s: s)}


def pose_correction_c_source(term, model, s: float, unit: str) -> TermC:
    """:class:`hexcal.terms.PoseCorrection`: each condition column is an input scalar
    ``hexcal_condition_COLUMN`` (deg, degC, N or N times the machine unit; default its reference,
    where the correction vanishes)."""
    kinds = [CONDITION_COLUMNS[v] for v in term.variables]
    per = np.array([_INPUT_UNITS[k][1](s) for k in kinds])
    units = [_INPUT_UNITS[k][0].format(unit=unit) for k in kinds]
    reference, scale = term.reference / per, term.scale / per
    coefficients = np.vstack([term.coefficients[:3] / s, term.coefficients[3:]])
    exponents = ",\n".join("    {" + ", ".join(str(e) for e in ex) + "}" for ex in term.exponents)
    names = [f"hexcal_condition_{v}" for v in term.variables]
    inputs = tuple(CInput(n, f"condition.{v}", (), (u,), f"operating condition {v} (the column {v}), default "
                                                      f"{c_double(r)} {u}, the pose correction's reference",
                          columns=(v,))
                   for n, v, u, r in zip(names, term.variables, units, reference))
    data = [
        f"#define HEXCAL_PC_VARIABLES {len(term.variables)}",
        f"#define HEXCAL_PC_MONOMIALS {len(term.exponents)}",
        *(f"/* input: {i.what} */\nstatic double {i.variable} = {c_double(r)};\n" for i, r in zip(inputs, reference)),
        _array("hexcal_pc_reference", reference, f"pose correction: reference of {', '.join(term.variables)}, "
                                                 f"{', '.join(units)}"),
        _array("hexcal_pc_scale", scale, "pose correction: one unit of x_j, in the units of the reference"),
        f"/* pose correction: exponents of the variables in each monomial */\n"
        f"static const int hexcal_pc_exponents[{len(term.exponents)}][{len(term.variables)}] = {{\n{exponents}\n}};\n",
        _array("hexcal_pc_coefficients", coefficients, f"pose correction C: rows x y z ({unit}), rx ry rz (rad), "
                                                       "one column per monomial"),
    ]
    return TermC(data, _POSE_CORRECTION % ", ".join(names), inputs)


# The C writer of each model term (hexcal.terms): the term's TermC for a model in machine units of ``s``
# m (its data, its function named as the module docstring says, its inputs).
TERM_C_SOURCES = {"nonlinearity": nonlinearity_c_source, "compliance": compliance_c_source,
                  "thermal": thermal_c_source, "pose_correction": pose_correction_c_source}
