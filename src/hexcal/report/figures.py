"""The report's figures, drawn with matplotlib's object API on the Agg canvas (no pyplot, no
display, no global backend change). Every function returns a :class:`matplotlib.figure.Figure`;
:func:`render` turns one into PNG and SVG bytes.

Values are plotted in the model file's units (``Units``); inputs are SI unless a docstring says
otherwise.
"""

from __future__ import annotations

import io

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from ..io.units import Units

__all__ = [
    "render",
    "convergence",
    "residuals",
    "parameters",
    "singular_values",
    "accuracy_vs_poses",
    "accuracy_map",
    "accuracy_slices",
    "hexapod_drawing",
    "error_distribution",
    "sensitivity_bars",
    "term_curves",
]

BLUE, ORANGE, GREY, RED = "#1f77b4", "#ff7f0e", "#7f7f7f", "#d62728"


def _figure(width: float, height: float) -> Figure:
    fig = Figure(figsize=(width, height), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def render(fig: Figure, dpi: int = 110) -> tuple[bytes, bytes]:
    """``(png, svg)`` bytes of a figure."""
    png, svg = io.BytesIO(), io.BytesIO()
    fig.savefig(png, format="png", dpi=dpi)
    fig.set_layout_engine("none")  # keep the layout just computed: the SVG needs no second pass
    fig.savefig(svg, format="svg", metadata={"Date": None})
    return png.getvalue(), svg.getvalue()


def _positive(v) -> np.ndarray:
    """Values for a log axis: missing values (None) become NaN (not drawn) and zeros (exact fits)
    are drawn a decade below the smallest positive value."""
    v = np.array([np.nan if x is None else x for x in np.ravel(v)], dtype=float).reshape(np.shape(v))
    pos = v[v > 0]
    floor = pos.min() / 10.0 if pos.size else 1.0
    return np.where(np.isnan(v) | (v > 0), v, floor)


def convergence(history: list[dict], units: Units) -> Figure:
    """RMSPE and RMSOE against iteration on a log scale (the paper's Figure 3). ``history``
    entries are ``{iteration, rmspe, rmsoe}`` in model units (as in ``result.json``)."""
    fig = _figure(7.5, 3.2)
    it = [h["iteration"] for h in history]
    for ax, key, label, color in (
        (fig.add_subplot(1, 2, 1), "rmspe", f"RMSPE [{units.length}]", BLUE),
        (fig.add_subplot(1, 2, 2), "rmsoe", f"RMSOE [{units.angle}]", ORANGE),
    ):
        ax.semilogy(it, _positive([h[key] for h in history]), "o-", color=color)
        ax.set_xlabel("iteration (0 = nominal model)")
        ax.set_ylabel(label)
        if len(it) <= 12:  # one tick per iteration; longer runs keep matplotlib's integer ticks
            ax.set_xticks(it)
        else:
            ax.xaxis.get_major_locator().set_params(integer=True)
        ax.grid(True, which="both", alpha=0.3)
    fig.suptitle("Convergence of the pose errors on the measured poses")
    return fig


def residuals(before: list[dict], after: list[dict], outliers: set, units: Units) -> Figure:
    """Per-pose position and orientation errors before and after calibration (model units, as
    ``result.json``'s ``per_pose`` lists), outliers marked."""
    fig = _figure(7.5, 4.6)
    ids = [r["id"] for r in after]
    x = np.arange(len(ids))
    out = np.array([i in outliers for i in ids], dtype=bool)
    for row, key, unit in ((1, "position", units.length), (2, "orientation", units.angle)):
        ax = fig.add_subplot(2, 1, row)
        b = _positive([r[key] for r in before])
        a = _positive([r[key] for r in after])
        ax.semilogy(x, b, "o", color=GREY, label="before (nominal model)", ms=4)
        ax.semilogy(x, a, "o", color=BLUE, label="after (calibrated model)", ms=4)
        if out.any():
            ax.semilogy(x[out], a[out], "x", color=RED, ms=10, mew=2, label="outlier")
        ax.set_ylabel(f"{key} error [{unit}]")
        ax.grid(True, which="both", alpha=0.3)
        if len(ids) <= 40:
            ax.set_xticks(x, ids, rotation=90 if len(ids) > 12 else 0, fontsize=7)
        if row == 1:
            ax.legend(fontsize=8, loc="best")
    ax.set_xlabel("pose id")
    fig.suptitle("Residuals per measured pose")
    return fig


def term_curves(x, delta, sigma, measured, units: Units, curve) -> Figure:
    """A model term's fitted correction of each leg, ``delta_i`` against the term's variable (the
    strut length, the leg force, ...), or of each axis of a tool offset (``curve.panels``), with its
    95% band (+/- 1.96 sigma) and ticks at the measured values; inputs SI, ``(6, M)`` for ``x``,
    ``delta``, ``sigma`` and a list of 6 arrays (or None) for ``measured``. ``curve`` is the term's
    :class:`hexcal.terms.TermCurve` (axes, panels and title)."""
    file_units = {"length": (units.length_scale, units.length), "angle": (units.angle_scale, units.angle)}
    xs, xunit = file_units.get(curve.kind, (1.0, curve.unit))
    panels = curve.panels or tuple((f"leg {i + 1}", "length") for i in range(6))
    fig = _figure(9.0, 5.0)
    for i, (title, kind) in enumerate(panels):
        ax = fig.add_subplot(2, 3, i + 1)
        ys, yunit = file_units[kind]
        L, d, s = x[i] / xs, delta[i] / ys, sigma[i] / ys
        ax.fill_between(L, d - 1.96 * s, d + 1.96 * s, color=BLUE, alpha=0.25, lw=0, label="95% band")
        ax.plot(L, d, color=BLUE, label="fitted")
        if measured is not None and measured[i] is not None and len(measured[i]):
            ax.plot(measured[i] / xs, np.full(len(measured[i]), ax.get_ylim()[0]), "|", color=GREY, ms=8,
                    label=f"measured {curve.variable}s")
        ax.axhline(0.0, color=GREY, lw=0.6)
        ax.set_title(title, fontsize=9)
        ax.grid(True, alpha=0.3)
        if i >= 3:
            ax.set_xlabel(f"{curve.variable} [{xunit}]")
        if i % 3 == 0:
            ax.set_ylabel(f"{'offset' if curve.panels else 'delta'} [{yunit}]")
        if i == 0:
            ax.legend(fontsize=7, loc="best")
    fig.suptitle(curve.title)
    return fig


def parameters(names, correction, std, identifiable, kinds, units: Units) -> Figure:
    """Identified corrections (estimate - nominal) with 1-sigma error bars, lengths and angles in
    separate panels; inputs in model units; unidentifiable parameters drawn hollow."""
    names = list(names)
    correction, std = np.asarray(correction, float), np.asarray(std, float)
    ident = np.asarray(identifiable, bool)
    kinds = np.asarray(kinds)
    groups = [("length", f"correction [{units.length}]"), ("angle", f"correction [{units.angle}]"),
              ("gain", f"correction [{units.length}/reading]"), ("compliance", f"correction [{units.length}/N]"),
              ("expansion", "correction [1/K]")]
    groups = [(k, lab) for k, lab in groups if np.any(kinds == k)]
    ratios = [max(1, int(np.sum(kinds == k))) for k, _ in groups]
    fig = _figure(9.0, 4.5)
    gs = fig.add_gridspec(1, len(groups), width_ratios=ratios)
    for g, (kind, label) in enumerate(groups):
        ax = fig.add_subplot(gs[0, g])
        idx = np.flatnonzero(kinds == kind)
        x = np.arange(len(idx))
        ok = ident[idx]
        err = np.where(np.isfinite(std[idx]), std[idx], 0.0)
        ax.errorbar(x[ok], correction[idx][ok], yerr=err[ok], fmt="o", ms=3, color=BLUE, ecolor=ORANGE,
                    capsize=2, label="identifiable (error bar: 1 sigma)")
        if (~ok).any():
            ax.plot(x[~ok], correction[idx][~ok], "o", mfc="none", color=GREY, ms=4, label="not identifiable")
        ax.axhline(0.0, color="black", lw=0.6)
        ax.set_xticks(x, [names[i] for i in idx], rotation=90, fontsize=6)
        ax.set_ylabel(label)
        ax.grid(True, axis="y", alpha=0.3)
        if g == 0:
            ax.legend(fontsize=7, loc="best")
    fig.suptitle("Identified parameter corrections")
    return fig


def singular_values(s, rank: int) -> Figure:
    """Singular value spectrum of the column-scaled identification Jacobian, rank gap marked."""
    s = _positive(np.asarray(s, float))
    fig = _figure(7.0, 3.4)
    ax = fig.add_subplot()
    k = np.arange(1, len(s) + 1)
    ax.semilogy(k[:rank], s[:rank], "o", color=BLUE, ms=4, label=f"identifiable ({rank})")
    if len(s) > rank:
        ax.semilogy(k[rank:], s[rank:], "o", color=RED, ms=4, label=f"null space ({len(s) - rank})")
        ax.axvline(rank + 0.5, color=GREY, ls="--")
        if rank > 0:
            ax.annotate(f"rank gap: {s[rank - 1] / s[rank]:.1e}", (rank + 0.5, np.sqrt(s[rank - 1] * s[rank])),
                        xytext=(8, 0), textcoords="offset points", fontsize=9)
    ax.set_xlabel("index")
    ax.set_ylabel("singular value (scaled Jacobian)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    ax.set_title("Identifiability: singular values of the scaled identification Jacobian")
    return fig


def accuracy_vs_poses(n, position, orientation, measured: int, units: Units, plan=None) -> Figure:
    """Predicted RMS pose error of a calibration against the number of poses (the paper's
    Figure 4); sizes above ``measured`` use extra random workspace poses (dashed). ``plan`` is an
    optional ``(n, position, orientation)`` curve of a measurement plan's first n poses."""
    n = np.asarray(n)
    fig = _figure(7.5, 3.2)
    for col, values, label, color in ((1, position / units.length_scale, f"RMS position error [{units.length}]", BLUE),
                                      (2, orientation / units.angle_scale, f"RMS orientation error [{units.angle}]",
                                       ORANGE)):
        ax = fig.add_subplot(1, 2, col)
        m = n <= measured
        ax.semilogy(n[m], _positive(values[m]), "o-", color=color, ms=3, label="subsets of the measured poses")
        if (~m).any():
            j = np.flatnonzero(~m)
            j = np.concatenate([[j[0] - 1], j]) if j[0] > 0 else j
            ax.semilogy(n[j], _positive(values[j]), "--", color=color, label="plus random workspace poses")
        if plan is not None:
            scale = units.length_scale if col == 1 else units.angle_scale
            ax.semilogy(plan[0], _positive(plan[col] / scale), "s-", color=GREY, ms=3, label="measurement plan (in order)")
        ax.axvline(measured, color=GREY, lw=0.8, ls=":")
        ax.set_xlabel("number of poses")
        ax.set_ylabel(label)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle("Predicted accuracy against the number of measured poses (Cramer-Rao)")
    return fig


def accuracy_map(xyz, sigma_position, sigma_orientation, units: Units, title: str) -> Figure:
    """Predicted 1-sigma position and orientation uncertainty at workspace poses: x-y and x-z
    views of the tool positions ``xyz`` (N, 3), coloured by uncertainty (SI inputs)."""
    xyz = np.asarray(xyz) / units.length_scale
    fig = _figure(9.0, 6.4)
    order = np.argsort(sigma_position)
    for row, (values, label) in enumerate(((np.asarray(sigma_position) / units.length_scale, f"1-sigma position [{units.length}]"),
                                           (np.asarray(sigma_orientation) / units.angle_scale, f"1-sigma orientation [{units.angle}]"))):
        order = np.argsort(values)
        for col, (a, b) in enumerate(((0, 1), (0, 2))):
            ax = fig.add_subplot(2, 2, 2 * row + col + 1)
            sc = ax.scatter(xyz[order, a], xyz[order, b], c=values[order], s=8, cmap="viridis")
            ax.set_xlabel(f"{'xyz'[a]} [{units.length}]")
            ax.set_ylabel(f"{'xyz'[b]} [{units.length}]")
            ax.set_aspect("equal", adjustable="datalim")
            fig.colorbar(sc, ax=ax, label=label, shrink=0.9)
    fig.suptitle(title)
    return fig


def accuracy_slices(plane, profiles, half_widths, title: str) -> Figure:
    """Predicted 1-sigma uncertainty on slices a person can read: the x-y plane through home (at
    the home orientation) and the line along each of the six box coordinates through home.

    ``plane`` is ``(dx, dy, sigma_position, sigma_orientation)``, ``dx`` ``(nx,)`` and ``dy``
    ``(ny,)`` offsets (m), the sigmas ``(ny, nx)``; ``profiles`` is ``(t, sigma_position,
    sigma_orientation)`` with ``t`` ``(K,)`` in [-1, 1] (fraction of the half-width) and the
    sigmas ``(6, K)``, one row per box coordinate; ``half_widths`` ``(6,)`` (m, rad). SI inputs;
    each panel is drawn in the unit that fits its values (:mod:`hexcal.formatting`)."""
    from ..formatting import unit_for

    dx, dy, sp, so = plane
    t, pp, po = profiles
    lu, ls = unit_for(np.concatenate([dx, dy]), "length")
    fig = _figure(9.0, 7.2)
    gs = fig.add_gridspec(2, 2)
    for col, (values, kind, name) in enumerate(((sp, "length", "position"), (so, "angle", "orientation"))):
        unit, scale = unit_for(np.ravel(values), kind)
        ax = fig.add_subplot(gs[0, col])
        mesh = ax.pcolormesh(dx / ls, dy / ls, values / scale, shading="auto", cmap="viridis")
        ax.contour(dx / ls, dy / ls, values / scale, levels=6, colors="white", linewidths=0.6)
        ax.plot([0], [0], "+", color="white", ms=10, mew=1.5)
        ax.set_xlabel(f"x offset from home [{lu}]")
        ax.set_ylabel(f"y offset from home [{lu}]")
        ax.set_aspect("equal")
        bar = fig.colorbar(mesh, ax=ax, shrink=0.85)
        bar.set_label(f"1-sigma {name} [{unit}]")
        bar.formatter.set_useOffset(False)
        ax.set_title(f"{name}, x-y plane through home", fontsize=9)
    axis_labels = ("x", "y", "z", "rx", "ry", "rz")
    for col, (values, kind, name) in enumerate(((pp, "length", "position"), (po, "angle", "orientation"))):
        unit, scale = unit_for(np.ravel(values), kind)
        ax = fig.add_subplot(gs[1, col])
        for k, label in enumerate(axis_labels):
            hw = half_widths[k]
            span = f"+/-{hw / ls:.3g} {lu}" if k < 3 else f"+/-{np.degrees(hw):.3g} deg"
            ax.plot(t, values[k] / scale, "-" if k < 3 else "--", label=f"along {label} ({span})")
        ax.set_xlabel("offset from home / half-width of the box")
        ax.set_ylabel(f"1-sigma {name} [{unit}]")
        ax.yaxis.get_major_formatter().set_useOffset(False)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=6.5, ncol=2)
        ax.set_title(f"{name} along each axis through home", fontsize=9)
    fig.suptitle(title)
    return fig


def hexapod_drawing(nominal, calibrated, measured_xyz, exaggeration: float, units: Units) -> Figure:
    """3-D drawing at home of the nominal (grey) and calibrated (red) hexapods in {W}, the
    calibrated joints displaced from the nominal ones ``exaggeration`` times, and the measured
    tool positions ``(N, 3)`` (SI, or None)."""
    fig = _figure(7.5, 6.5)
    ax = fig.add_subplot(projection="3d")
    s = units.length_scale

    def world(model, base_joints, platform_joints):
        W = model.world_base
        b = base_joints @ W[:3, :3].T + W[:3, 3]
        P = W @ model.home
        a = platform_joints @ P[:3, :3].T + P[:3, 3]
        return b / s, a / s

    def ring(ax, pts, **kw):
        loop = np.vstack([pts, pts[:1]])
        ax.plot(loop[:, 0], loop[:, 1], loop[:, 2], **kw)

    bn, an = world(nominal, nominal.base_joints, nominal.platform_joints)
    k = exaggeration
    bc, ac = world(nominal, nominal.base_joints + k * (calibrated.base_joints - nominal.base_joints),
                   nominal.platform_joints + k * (calibrated.platform_joints - nominal.platform_joints))
    for b, a, color, label, lw in ((bn, an, GREY, "nominal", 1.5), (bc, ac, RED, f"calibrated (joint moves x{k:g})", 1.0)):
        ring(ax, b, color=color, lw=lw, label=label)
        ring(ax, a, color=color, lw=lw)
        for i in range(6):
            ax.plot(*np.column_stack([b[i], a[i]]), color=color, lw=lw * 0.8)
        ax.scatter(*b.T, color=color, s=12)
        ax.scatter(*a.T, color=color, s=12)
    if measured_xyz is not None and len(measured_xyz):
        m = np.asarray(measured_xyz) / s
        ax.scatter(m[:, 0], m[:, 1], m[:, 2], color=BLUE, s=10, depthshade=False, label="measured tool positions")
    ax.set_xlabel(f"x [{units.length}]")
    ax.set_ylabel(f"y [{units.length}]")
    ax.set_zlabel(f"z [{units.length}]")
    pts = np.vstack([bn, an, bc, ac] + ([np.asarray(measured_xyz) / s] if measured_xyz is not None and len(measured_xyz) else []))
    centre, half = pts.mean(axis=0), (pts.max(axis=0) - pts.min(axis=0)).max() / 2
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half, centre[2] + half)
    ax.legend(fontsize=8, loc="upper left")
    ax.set_title("Nominal against calibrated geometry, at home, in {W}")
    return fig


def error_distribution(results, units: Units) -> Figure:
    """Tolerance analysis: per-pose 95% position and orientation errors against how far the pose
    is towards the workspace edge, for each method's :class:`~hexcal.accuracy.AccuracyResult`."""
    fig = _figure(8.0, 3.4)
    for col, key, scale, unit in ((1, "position_p95", units.length_scale, units.length),
                                  (2, "orientation_p95", units.angle_scale, units.angle)):
        ax = fig.add_subplot(1, 2, col)
        for r, color in zip(results, (BLUE, ORANGE)):
            v = getattr(r.errors, key) / scale
            ax.plot(r.workspace.edge_fraction(), v, ".", ms=2 if len(v) > 2000 else 4, color=color, alpha=0.5,
                    label=r.method)
        ax.set_xlabel("distance towards the box edge (0 home, 1 edge)")
        ax.set_ylabel(f"95% {key.split('_')[0]} error [{unit}]")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8, markerscale=3)
    fig.suptitle("Pose error over the workspace (per pose, 95% of machines)")
    return fig


def sensitivity_bars(sens, top: int = 15) -> Figure:
    """The largest contributions to the mean squared position and orientation error."""
    fig = _figure(8.0, 4.0)
    for col, share, label in ((1, sens.position_share, "position"), (2, sens.orientation_share, "orientation")):
        ax = fig.add_subplot(1, 2, col)
        idx = np.argsort(-share)[:top][::-1]
        ax.barh(np.arange(len(idx)), 100 * share[idx], color=BLUE if col == 1 else ORANGE)
        ax.set_yticks(np.arange(len(idx)), [sens.names[i] for i in idx], fontsize=7)
        ax.set_xlabel(f"share of mean squared {label} error [%]")
        ax.grid(True, axis="x", alpha=0.3)
    fig.suptitle("Sensitivity: which tolerances matter")
    return fig
