"""The calibrated model as C: one source for ``export --format c-header`` and the LinuxCNC component.

:func:`c_model_source` writes ``static`` data and ``static inline`` functions, lengths in a machine
unit, that repeat hexcal's kinematics operation for operation:

* ``hexcal_inverse_kinematics``: ``T_A^B = (T_B^W)^-1 . T_D^W . (T_D^A)^-1``, ``L_i = |R a_i + t - b_i|``,
  then the leg model turns each strut length into the leg reading (the command);
* ``hexcal_forward_kinematics``: the leg model turns readings into strut lengths, then the Newton
  iteration of :mod:`hexcal.kinematics` (same LU with partial pivoting, same exponential-map update,
  same assembly-mode check) on ``T_A^B``, and ``T_D^W = T_B^W . T_A^B . T_D^A``;
* ``hexcal_matrix_from_xyzabc`` / ``hexcal_xyzabc_from_matrix``: LinuxCNC's pose ``x y z a b c``
  (``R = Rz(c) Ry(b) Rx(a)``, degrees; scipy ``"xyz"``).

**The leg model** (``hexcal_strut_length``, ``hexcal_leg_reading`` and ``hexcal_leg_stretch``) is
the only place where a leg's non-geometric terms live: encoder gain and offset, the reading
nonlinearity of :mod:`hexcal.terms` when the model has it (:data:`_LEG_MODEL_NONLINEAR`: the
reading from the length is explicit, the length from the reading is the same Newton solve as
:meth:`hexcal.terms.ReadingNonlinearity.solve`), the thermal growth
(:data:`_LEG_MODEL_THERMAL`, the legs' temperatures in ``hexcal_leg_temperature``), and the
pose-dependent stretch of the axial leg compliance (:data:`_COMPLIANCE_STRETCH`: the leg forces of the pose under the payload and
``hexcal_extra_load``, which the caller sets per pose; zero otherwise). The inverse kinematics
subtracts the stretch at the target pose; the forward kinematics iterates the length-pose fixed
point as :func:`hexcal.kinematics.forward_kinematics` does. Each term writes its data and leg
model (:data:`TERM_C_SOURCES`); the kinematics call nothing else.

The model's own constants (``(T_B^W)^-1`` and ``(T_D^A)^-1`` included) are computed once by numpy
and written with 17 significant digits, so a header in metres holds hexcal's exact doubles.
"""

from __future__ import annotations

import math

import numpy as np

from ..frames import invert
from ..kinematics import COUPLED_MAX_ITER, DEFAULT_MAX_ITER, DEFAULT_TOL
from ..model import Hexapod
from ..terms import NEWTON_STEPS

__all__ = ["c_model_source", "c_double", "FK_MAX_ERROR"]

FK_MAX_ERROR = 1e6  # m: a larger leg residual means the iteration diverged (as in hexcal.kinematics)


def c_double(v: float) -> str:
    """A double as a C literal that reads back to the same value (``HUGE_VAL`` for infinities)."""
    if math.isinf(v):
        return "HUGE_VAL" if v > 0 else "-HUGE_VAL"
    text = repr(float(v))
    return text if any(c in text for c in ".e") else text + ".0"


def _array(name: str, values: np.ndarray, comment: str) -> str:
    values = np.asarray(values, dtype=float)
    dims = "".join(f"[{n}]" for n in values.shape)
    if values.ndim == 2:
        body = ",\n".join("    {" + ", ".join(c_double(v) for v in row) + "}" for row in values)
        return f"/* {comment} */\nstatic const double {name}{dims} = {{\n{body}\n}};\n"
    return f"/* {comment} */\nstatic const double {name}{dims} = {{{', '.join(c_double(v) for v in values)}}};\n"


def _scaled_transform(T: np.ndarray, scale: float) -> np.ndarray:
    out = np.array(T, dtype=float)
    out[:3, 3] /= scale
    return out


# The leg model: strut length <-> reading for one leg. Non-geometric leg terms are added here (with
# their data arrays in c_model_source), and nowhere else.
_LEG_MODEL = """/* Leg model: joint-to-joint strut length L (machine units) from the leg reading q of leg i, and its
 * inverse. Every non-geometric term of a leg lives here; the kinematics below call nothing else. */
static inline double hexcal_strut_length(int i, double q)
{
    return hexcal_leg_gains[i] * q + hexcal_leg_offsets[i];
}

static inline double hexcal_leg_reading(int i, double L)
{
    return (L - hexcal_leg_offsets[i]) / hexcal_leg_gains[i];
}
"""

# The pose-dependent part of the leg model: zero, or a term's (axial leg compliance).
_NO_STRETCH = """/* Pose-dependent stretch of each leg at the platform pose P = T_A^B (machine units): none in this
 * model. Returns 0 at a singular pose. */
static inline int hexcal_leg_stretch(const double P[4][4], double stretch[6])
{
    (void)P;
    for (int i = 0; i < 6; i++)
        stretch[i] = 0.0;
    return 1;
}
"""

_COMPLIANCE_STRETCH = """/* Axial leg compliance: the stretch c_i F_i of each leg (machine units) at the platform pose
 * P = T_A^B, F = M^-T w the axial leg forces (N, tension positive) that carry the wrench w on the
 * platform (about the origin of {A}, axes of {B}) of the payload and of hexcal_extra_load, M the
 * kinematic Jacobian (rows [u_i, (R a_i) x u_i]). Returns 0 at a singular pose. */
static double hexcal_extra_load[6] = {0.0, 0.0, 0.0, 0.0, 0.0, 0.0}; /* set per pose: fx fy fz (N), mx my mz
                                     (N times HEXCAL_LENGTH_UNIT) in {W}, about the origin of {D} */
static inline int hexcal_lu6(double M[6][6], int perm[6]); /* below, with the kinematics */
static inline void hexcal_lu6_solve(const double LU[6][6], const int perm[6], const double rhs[6], double out[6]);

static inline int hexcal_leg_stretch(const double P[4][4], double stretch[6])
{
    double MT[6][6], w[6], F[6], rc[3], rd[3], fl[3], ml[3], f[3];
    int perm[6];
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
        stretch[i] = hexcal_leg_compliance[i] * F[i];
    return 1;
}
"""

_LEG_MODEL_NONLINEAR = """/* Leg model: joint-to-joint strut length L (machine units) from the leg reading q of leg i, and its
 * inverse, with the reading nonlinearity L = gain * q + offset + delta_i(L),
 * delta_i(L) = sum_{k=2..K} c_ik x^k, x = (L - centre_i) / scale. Every non-geometric term of a leg
 * lives here; the kinematics below call nothing else. */
static inline double hexcal_leg_delta(int i, double L, double *slope)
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

static inline double hexcal_strut_length(int i, double q)
{
    const double linear = hexcal_leg_gains[i] * q + hexcal_leg_offsets[i];
    double L = linear, slope;
    for (int n = 0; n < HEXCAL_LEG_NL_STEPS; n++) { /* Newton on L - delta(L) = gain * q + offset */
        const double f = L - hexcal_leg_delta(i, L, &slope) - linear;
        L -= f / (1.0 - slope);
        if (fabs(f) <= 1e-15 * fmax(1.0, fabs(L)))
            break;
    }
    return L;
}

static inline double hexcal_leg_reading(int i, double L)
{
    double slope;
    return (L - hexcal_leg_delta(i, L, &slope) - hexcal_leg_offsets[i]) / hexcal_leg_gains[i];
}
"""


_KINEMATICS = r"""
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

/* Leg readings (commands) that put the tool frame {D} at T_world_tool = T_D^W (row-major 4x4, lengths
 * in HEXCAL_LENGTH_UNIT). All six readings are always computed, never clipped; the return value is the
 * number of legs outside their stroke limits (0: the pose is reachable). */
static inline int hexcal_inverse_kinematics(const double T_world_tool[4][4], double readings[6])
{
    double WT[4][4], P[4][4], L[6];
    int outside = 0;
    hexcal_mul4(hexcal_base_world, T_world_tool, WT);
    hexcal_mul4(WT, hexcal_tool_platform, P);
    hexcal_platform_strut_lengths(P, L);
    double stretch[6];
    if (!hexcal_leg_stretch(P, stretch))
        for (int i = 0; i < 6; i++)
            stretch[i] = NAN; /* a singular pose carries no load: no command */
    for (int i = 0; i < 6; i++) {
        readings[i] = hexcal_leg_reading(i, L[i] - stretch[i]);
        if (!(L[i] >= hexcal_leg_min[i] && L[i] <= hexcal_leg_max[i]))
            outside++;
    }
    return outside;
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

/* Tool pose T_D^W (out) from leg readings, starting Newton's method at the tool pose T_seed (a
 * previous solution, or HEXCAL_HOME_WORLD_TOOL); tol, max_iter, max_error as for
 * hexcal_platform_forward (HEXCAL_FK_TOL, HEXCAL_FK_MAX_ITER, HEXCAL_FK_MAX_ERROR: hexcal's defaults).
 * Returns a HEXCAL_FK_ code; T_world_tool is written only on success. */
static inline int hexcal_forward_kinematics(const double readings[6], const double T_seed[4][4],
                                            double T_world_tool[4][4], double tol, int max_iter,
                                            double max_error, int *iterations, double *residual)
{
    double linear[6], stretch[6], lengths[6], WT[4][4], P[4][4];
    for (int i = 0; i < 6; i++)
        linear[i] = hexcal_strut_length(i, readings[i]);
    hexcal_mul4(hexcal_base_world, T_seed, WT);
    hexcal_mul4(WT, hexcal_tool_platform, P);
    /* the lengths depend on the pose they produce through the stretch (a fixed point, as in
     * hexcal.kinematics): solve, take the stretch at the solution, until it moves by no more than tol */
    int code = hexcal_leg_stretch(P, stretch) ? HEXCAL_FK_NO_CONVERGENCE : HEXCAL_FK_SINGULAR;
    *iterations = 0;
    for (int n = 0; n < HEXCAL_STRETCH_MAX_ITER && code == HEXCAL_FK_NO_CONVERGENCE; n++) {
        int it;
        for (int i = 0; i < 6; i++)
            lengths[i] = linear[i] + stretch[i];
        code = hexcal_platform_forward(lengths, P, tol, max_iter, max_error, &it, residual);
        *iterations += it;
        if (code != HEXCAL_FK_OK)
            break;
        if (!hexcal_leg_stretch(P, stretch)) {
            code = HEXCAL_FK_SINGULAR;
            break;
        }
        double change = 0.0;
        for (int i = 0; i < 6; i++)
            change = fmax(change, fabs(linear[i] + stretch[i] - lengths[i]));
        if (change > tol)
            code = HEXCAL_FK_NO_CONVERGENCE;
    }
    if (code == HEXCAL_FK_OK)
        hexcal_world_tool_from_platform(P, T_world_tool);
    return code;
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


def c_model_source(model: Hexapod, unit_scale: float, unit: str) -> str:
    """Data and functions of the model (no include guard), lengths in machine units of
    ``unit_scale`` metres (``unit`` names them). Needs ``<math.h>``."""
    s = unit_scale
    lmin = np.full(6, -np.inf) if model.leg_min is None else model.leg_min / s
    lmax = np.full(6, np.inf) if model.leg_max is None else model.leg_max / s
    gains = np.ones(6) if model.readings == "length" else model.leg_gains / s
    home_tool = model.world_base @ model.home @ model.platform_tool
    parts = [
        f'#define HEXCAL_LENGTH_UNIT "{unit}"',
        f"#define HEXCAL_FK_TOL {c_double(DEFAULT_TOL / s)} /* hexcal's default, {unit} */",
        f"#define HEXCAL_FK_MAX_ITER {DEFAULT_MAX_ITER}",
        f"#define HEXCAL_FK_MAX_ERROR {c_double(FK_MAX_ERROR / s)} /* {unit} */",
        "",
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
    if len(model.terms) > 1:
        raise ValueError(f"the C reference code carries one model term at a time; the model has "
                         f"{', '.join(t.name for t in model.terms)}")
    parts.append(f"#define HEXCAL_STRETCH_MAX_ITER {COUPLED_MAX_ITER}")
    leg_model = _LEG_MODEL + _NO_STRETCH
    for term in model.terms:  # each term writes its data and its leg model (TERM_C_SOURCES)
        if term.name not in TERM_C_SOURCES:  # the pose correction offsets the tool, not a leg
            raise ValueError(f"the C reference code cannot carry the model's [terms.{term.name}] yet (its leg model "
                             "holds leg terms only): export --format json, which carries it")
        data, leg_model = TERM_C_SOURCES[term.name](term, model, s, unit)
        parts += data
    parts += [leg_model, _KINEMATICS]
    return "\n".join(parts)


def nonlinearity_c_source(nl, model, s: float, unit: str):
    """Data and leg model of :class:`hexcal.terms.ReadingNonlinearity` in machine units of ``s`` m."""
    return [
        f"#define HEXCAL_LEG_NL_ORDER {nl.order}",
        f"#define HEXCAL_LEG_NL_STEPS {NEWTON_STEPS}",
        f"#define HEXCAL_LEG_NL_SCALE {c_double(nl.scale / s)} /* {unit} */",
        _array("hexcal_leg_nl", nl.coefficients / s, f"reading nonlinearity c_ik, k = 2..K, {unit}"),
        _array("hexcal_leg_nl_centre", nl.centre / s, f"length where x = 0, {unit}"),
    ], _LEG_MODEL_NONLINEAR + _NO_STRETCH


_LEG_MODEL_THERMAL = """/* Leg model: joint-to-joint strut length L (machine units) from the leg reading q of leg i, and its
 * inverse, with the thermal growth L = gain * q + offset + alpha_i L (T_i - T_ref), T_i the leg's
 * temperature in hexcal_leg_temperature (degC, set by the caller; T_ref by default). Every
 * non-geometric term of a leg lives here; the kinematics below call nothing else. */
static double hexcal_leg_temperature[6] = {HEXCAL_THERMAL_REFERENCE, HEXCAL_THERMAL_REFERENCE, HEXCAL_THERMAL_REFERENCE,
                                           HEXCAL_THERMAL_REFERENCE, HEXCAL_THERMAL_REFERENCE, HEXCAL_THERMAL_REFERENCE};

static inline double hexcal_strut_length(int i, double q)
{
    return (hexcal_leg_gains[i] * q + hexcal_leg_offsets[i])
           / (1.0 - hexcal_leg_expansion[i] * (hexcal_leg_temperature[i] - HEXCAL_THERMAL_REFERENCE));
}

static inline double hexcal_leg_reading(int i, double L)
{
    return (L - hexcal_leg_expansion[i] * L * (hexcal_leg_temperature[i] - HEXCAL_THERMAL_REFERENCE)
            - hexcal_leg_offsets[i]) / hexcal_leg_gains[i];
}
"""


def thermal_c_source(term, model, s: float, unit: str):
    """Data and leg model of :class:`hexcal.terms.ThermalGrowth` (temperatures in degC)."""
    return [
        f"#define HEXCAL_THERMAL_REFERENCE {c_double(term.reference)} /* degC */",
        _array("hexcal_leg_expansion", term.coefficients[:, 0], "thermal expansion alpha_i, 1/K"),
    ], _LEG_MODEL_THERMAL + _NO_STRETCH


def compliance_c_source(term, model, s: float, unit: str):
    """Data and leg model of :class:`hexcal.terms.LegCompliance` in machine units of ``s`` m: the
    payload's weight in {B} (N) and centre of mass in {A}, the compliances in machine units per N."""
    V = model.platform_tool
    weight = term.mass * (model.world_base[:3, :3].T @ term.gravity)
    return [
        _array("hexcal_leg_compliance", term.coefficients[:, 0] / s, f"axial leg compliance c_i, {unit}/N"),
        _array("hexcal_payload_weight", weight, "payload weight m g in {B}, N"),
        _array("hexcal_payload_centre", (V[:3, :3] @ term.centre_of_mass + V[:3, 3]) / s,
               f"payload centre of mass in {{A}}, {unit}"),
    ], _LEG_MODEL + _COMPLIANCE_STRETCH


# The C writer of each model term (hexcal.terms): ``(data lines, leg model source)`` of a term of a
# model in machine units of ``s`` m; the leg model defines hexcal_strut_length, hexcal_leg_reading
# and hexcal_leg_stretch.
TERM_C_SOURCES = {"nonlinearity": nonlinearity_c_source, "compliance": compliance_c_source,
                  "thermal": thermal_c_source}
