"""Figures for people (PNG by default; the format follows the file suffix).

Drawn on ``matplotlib.figure.Figure`` with the Agg canvas, never through ``pyplot``: no
window is ever opened and the global backend is left alone, so plotting is safe in worker
processes and headless CI. Each figure is saved atomically; with ``path=None`` a plot
function returns its ``Figure`` instead of saving it.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import matplotlib
import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg, RendererAgg, get_hinting_flag
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator
from matplotlib.transforms import ScaledTranslation
from matplotlib.tri import Triangulation

from adaptive_wear.writers.atomic import atomic_path

if TYPE_CHECKING:  # annotations only: meshing imports numba and scipy (issue 15: the
    # figure helper imports this module before anything else of the cycle's)
    from meshing.surface import TriMesh

__all__ = [
    "plot_history",
    "plot_wear_map",
    "scar_level_mm",
    "plot_predicted_vs_measured",
    "plot_predicted_vs_measured_panels",
    "plot_influence",
    "plot_histogram",
    "plot_tornado",
]

DEFAULT_DPI = 150
#: Half-width of the tornado plot's x axis: room for a value label past a bar of +-1.
TORNADO_XLIM = 1.5
#: Titles longer than this many characters are wrapped: at 12 pt a character is about
#: 0.13 in wide (measured on DejaVu Sans), so 46 fit a 6.4 in figure with its margins.
TITLE_WIDTH = 46
#: The predicted-against-measured panels' fixed layout, inches: one cell (width, height)
#: per law; margins of its square log-log box (left: tick labels and the y label, right,
#: bottom: tick labels and the x label, top: the panel's title of up to three 8 pt lines,
#: PANEL_TITLE_LINE_IN more per line beyond three, for all rows);
#: the figure title's band (gap plus one 10 pt line each, and the gap above it).
PANEL_CELL_IN = (3.4, 3.6)
PANEL_MARGINS_IN = (0.62, 0.18, 0.5, 0.58)
PANEL_TITLE_LINE_IN = 0.14
PANEL_HEAD_IN = 0.2
PANEL_HEAD_LINE_IN = 0.19
PANEL_HEAD_TOP_IN = 0.08
#: Wear-rate units of the corroboration figures with Unicode superscripts (R\u00b2 likewise)
#: instead of mathtext's ``mm$^3$``: the same text, but the first mathtext string of a
#: process builds matplotlib's pyparsing grammar and each is parsed again per draw (about
#: a tenth of the panel figure's CPU time, issue 15). The other figures keep mathtext.
RATE_UNITS = "mm\u00b3/Mc"


def _wrapped(title: str, width: int = TITLE_WIDTH) -> str:
    import textwrap

    return "\n".join(textwrap.wrap(title, width)) if len(title) > width else title


class _TextRenderer(RendererAgg):
    """Agg renderer that draws each plain text as one bitmap, kept for reuse (issue 15).

    matplotlib 3.11 renders a text glyph by glyph: one FreeType render at the glyph's
    subpixel position and one composite per glyph (5,300 glyphs, a third of the panel
    figure's CPU time), after laying the string out again (FreeType and HarfBuzz load
    every glyph: about 0.1 ms a character). Here FreeType lays the string out and renders
    all its glyphs into one bitmap, composited once at the text's whole-pixel place:
    matplotlib 3.10's way of drawing a text. The same text, font, size, colour, angle and
    place; the glyphs sit on whole pixels within the string instead of at their subpixel
    positions, so the pixels differ slightly (ink box within a pixel, total ink within a
    few per cent: tests/test_plots_text.py). The bitmap does not depend on where the text
    goes, so it is kept (:data:`_TEXT_CACHE`, keyed by the font's properties, the dpi, the
    string, the hinting and antialiasing) with the extent the layout measures: a case
    name written in 11 panels, the axis labels and the tick labels are laid out once per
    process. Mathtext goes to matplotlib's own path; so does any text when this private
    API of matplotlib's is missing (another version).
    """

    def _bitmap(self, s: str, prop, antialiased: bool):
        """(image, x offset, y offset, descent, width, height) of ``s``, pixels."""
        family = tuple(prop.get_family())
        rc = matplotlib.rcParams
        key = (
            family, prop.get_style(), prop.get_variant(),
            prop.get_weight(), prop.get_stretch(), prop.get_size_in_points(),
            prop.get_file(), self.dpi, s, get_hinting_flag(), bool(antialiased),
            rc["text.hinting_factor"],
            # a generic family ("sans-serif") names the fonts rcParams list for it
            tuple(tuple(rc[f"font.{f}"]) for f in family if f in _GENERIC_FAMILIES),
        )  # fmt: skip
        hit = _TEXT_CACHE.get(key)
        if hit is not None:
            return hit
        font = self._prepare_font(prop)
        font.set_text(s, 0.0, flags=get_hinting_flag())
        font.draw_glyphs_to_bitmap(antialiased=bool(antialiased))
        w, h = font.get_width_height()
        xo, yo = font.get_bitmap_offset()
        # a copy: the font's own buffer is reused by its next text (draw_text_image reads
        # it only, but needs a writeable array)
        image = np.array(font.get_image())
        out = (image, xo / 64.0, yo / 64.0, font.get_descent() / 64.0, w / 64.0, h / 64.0)
        if len(_TEXT_CACHE) >= _TEXT_CACHE_SIZE:
            _TEXT_CACHE.clear()
        _TEXT_CACHE[key] = out
        return out

    def draw_text(self, gc, x, y, s, prop, angle, ismath=False, mtext=None):
        if ismath or not _FAST_TEXT:
            return super().draw_text(gc, x, y, s, prop, angle, ismath=ismath, mtext=mtext)
        try:
            image, xo, yo, descent, _, _ = self._bitmap(s, prop, gc.get_antialiased())
        except (AttributeError, TypeError):
            return super().draw_text(gc, x, y, s, prop, angle, ismath=ismath, mtext=mtext)
        # the bitmap's offset and the descent, turned with the text (as matplotlib 3.10)
        xd = descent * math.sin(math.radians(angle))
        yd = descent * math.cos(math.radians(angle))
        self._renderer.draw_text_image(image, round(x + xo + xd), round(y + yo + yd) + 1, angle, gc)

    def get_text_width_height_descent(self, s, prop, ismath):
        if ismath or not _FAST_TEXT:
            return super().get_text_width_height_descent(s, prop, ismath)
        try:
            _, _, _, descent, w, h = self._bitmap(s, prop, True)
        except (AttributeError, TypeError):
            return super().get_text_width_height_descent(s, prop, ismath)
        return w, h, descent


#: (font properties, dpi, string, hinting, antialiased, the rcParams that choose the font
#: file) -> a text's bitmap and extent
_TEXT_CACHE: dict = {}
_GENERIC_FAMILIES = ("serif", "sans-serif", "cursive", "fantasy", "monospace")
_TEXT_CACHE_SIZE = 4096
#: draw plain texts as one bitmap each (:class:`_TextRenderer`); False: glyph by glyph
_FAST_TEXT = True


class _Canvas(FigureCanvasAgg):
    """The Agg canvas with :class:`_TextRenderer` (same size, dpi and reuse rule)."""

    def get_renderer(self):
        w, h = self.get_width_height(physical=True)
        key = w, h, self.figure.dpi
        if self._lastKey != key:
            self.renderer = _TextRenderer(w, h, self.figure.dpi)
            self._lastKey = key
        return self.renderer


def _figure(figsize=(6.4, 4.8), *, layout: str | None = "constrained") -> Figure:
    """A figure on the Agg canvas (:class:`_Canvas`); ``layout=None`` for figures placed
    by hand (the constrained layout measures every text of the figure, repeatedly)."""
    fig = Figure(figsize=figsize, layout=layout)
    _Canvas(fig)
    return fig


def _save(fig: Figure, path: str | os.PathLike | None, dpi: float) -> Path | Figure:
    # path None: the figure itself, unsaved (adaptive_wear.api's .plot_*() methods)
    if path is None:
        return fig
    path = Path(path)
    fmt = path.suffix.lstrip(".").lower()
    if not fmt:
        raise ValueError(f"{path}: a figure file needs a suffix such as .png")
    with atomic_path(path, keep_suffix=True) as tmp:
        fig.savefig(tmp, format=fmt, dpi=dpi)
    return path


def _vector(name: str, values: Any, n: int | None = None) -> np.ndarray:
    arr = np.asarray(values, dtype=float).reshape(-1) if values is not None else np.zeros(0)
    if n is not None and len(arr) != n:
        raise ValueError(f"{name}: expected {n} values, got {len(arr)}")
    return arr


# ---- long-term history ---------------------------------------------------------------
def plot_history(
    path: str | os.PathLike,
    *,
    cycles_Mc: Sequence[float],
    volume_mm3: Sequence[float],
    label: str,
    measured: Mapping[str, Any] | None = None,
    density: float | None = 0.93,
    title: str | None = None,
    dpi: float = DEFAULT_DPI,
) -> Path:
    """Wear volume (mm^3) against cycles (million cycles), with the measured data.

    measured : a measured rate, ``{"rate_mm3_per_Mc": r, "sd_mm3_per_Mc": sd or None,
        "cycles_Mc": [...], "label": "..."}``, is drawn as the line r x cycles over the
        measured span (the last of ``cycles_Mc``, else the predicted span) with a +-sd
        band: a rate was not measured at each block, so no points; a measured curve,
        ``{"cycles_Mc": [...], "volume_mm3": [...], "sd_mm3": [...] or None, "label"}``,
        is drawn as markers with error bars
    density : mg/mm^3 for a second y axis in mg on the right; None for no mass axis
    """
    x = _vector("cycles_Mc", cycles_Mc)
    y = _vector("volume_mm3", volume_mm3, len(x))
    fig = _figure()
    ax = fig.add_subplot()
    ax.plot(x, y, "-o", color="C0", markersize=3, label=label)
    if measured is not None and measured.get("rate_mm3_per_Mc") is not None:
        rate = float(measured["rate_mm3_per_Mc"])
        sd = measured.get("sd_mm3_per_Mc")
        given = _vector("measured cycles_Mc", measured.get("cycles_Mc"))
        span = float(given.max()) if given.size else float(x.max()) if x.size else 1.0
        c = np.array([0.0, span])
        label = measured.get("label") or "measured"
        ax.plot(c, rate * c, "-", color="C3", label=f"{label}: {rate:.3g} mm$^3$/Mc")
        if sd is not None and math.isfinite(float(sd)):
            sdv = float(sd)
            ax.fill_between(
                c, (rate - sdv) * c, (rate + sdv) * c, color="C3", alpha=0.15, linewidth=0,
                label=f"measured +-1 SD ({sdv:.3g} mm$^3$/Mc)",
            )  # fmt: skip
    elif measured is not None:
        mx = _vector("measured cycles_Mc", measured["cycles_Mc"])
        my = _vector("measured volume_mm3", measured["volume_mm3"], len(mx))
        sd = measured.get("sd_mm3")
        yerr = None if sd is None else _vector("measured sd_mm3", sd, len(mx))
        ax.errorbar(
            mx,
            my,
            yerr=yerr,
            fmt="s",
            color="C3",
            markersize=5,
            capsize=3,
            linestyle="none",
            label=measured.get("label") or "measured",
        )
    ax.set_xlabel("cycles (million)")
    ax.set_ylabel("wear volume (mm$^3$)")
    ax.set_xlim(left=0)
    ax.set_ylim(bottom=0)
    ax.grid(True, alpha=0.3)
    if density is not None:
        rho = float(density)
        if not rho > 0:
            raise ValueError(f"density must be positive, got {density}")
        sec = ax.secondary_yaxis("right", functions=(lambda v: v * rho, lambda m: m / rho))
        sec.set_ylabel(f"wear mass (mg), density {rho:g} mg/mm$^3$")
    ax.legend(loc="upper left")
    ax.set_title(title if title is not None else "wear volume against cycles")
    return _save(fig, path, dpi)


# ---- wear map ------------------------------------------------------------------------
def _contour_edges(mesh: TriMesh) -> np.ndarray:
    """(e, 2) vertex ids of the edges that outline the surface seen along z.

    Open boundary edges and edges between an upward-facing and a not-upward-facing face:
    the projection of a closed surface is bounded by such edges.
    """
    if mesh.n_faces == 0:
        return np.zeros((0, 2), dtype=np.int64)
    up = mesh.face_normals[:, 2] > 0
    edges = np.sort(mesh.faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    face_up = np.repeat(up, 3)
    uniq, inverse, counts = np.unique(edges, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    n_up = np.bincount(inverse, weights=face_up, minlength=len(uniq))
    keep = (counts == 1) | ((n_up > 0) & (n_up < counts))
    return uniq[keep]


def _insert_view(ax, mesh: TriMesh, medial_sign: int) -> None:
    """Frame ``ax`` on the insert seen from above (mm, anterior up), sides named."""
    lo, hi = mesh.bounds[0, :2], mesh.bounds[1, :2]
    pad = 0.04 * max(float(np.max(hi - lo)), 1e-9)
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_aspect("equal")
    ax.set_xlabel("x, medial-lateral (mm)")
    ax.set_ylabel("y, anterior-posterior (mm), anterior up")
    right, left = ("medial", "lateral") if medial_sign == 1 else ("lateral", "medial")
    style = dict(transform=ax.transAxes, va="top", fontsize=9, color="0.25")
    ax.text(0.02, 0.98, left, ha="left", **style)
    ax.text(0.98, 0.98, right, ha="right", **style)


def plot_wear_map(
    path: str | os.PathLike,
    *,
    mesh: TriMesh,
    nodes: Sequence[int],
    values: Sequence[float],
    title: str,
    units_label: str = "wear depth (mm)",
    medial_sign: int = 1,
    cmap: str = "viridis",
    vmin: float | None = None,
    vmax: float | None = None,
    scar_level: float | None = None,
    dpi: float = DEFAULT_DPI,
) -> Path:
    """The articular surface seen from above (x-y plane of the tibial frame T).

    mesh : the whole insert surface (its projected outline is drawn in grey)
    nodes : (k,) vertex ids of the articular region
    values : (k,) value at each of ``nodes`` (mm for wear depth)
    medial_sign : +1 when +x is medial, -1 when -x is medial
    scar_level : when given (same units as ``values``, > 0), the wear scar's outline: the
        contour of ``values`` at this level, linearly interpolated on the triangles, drawn
        in red (see :func:`scar_level_mm` for the level the jobs use)

    Faces whose three vertices are all in ``nodes`` are coloured with Gouraud shading.
    x is horizontal (medial-lateral), y vertical with anterior up; equal aspect.
    """
    if medial_sign not in (1, -1):
        raise ValueError(f"medial_sign must be +1 or -1, got {medial_sign}")
    nodes = np.asarray(nodes, dtype=np.int64).reshape(-1)
    vals = _vector("values", values, len(nodes))
    if nodes.size and (nodes.min() < 0 or nodes.max() >= mesh.n_vertices):
        raise ValueError("nodes refer to vertices that are not in the mesh")
    if len(np.unique(nodes)) != len(nodes):
        raise ValueError("nodes must not repeat")
    if not np.isfinite(vals).all():
        raise ValueError("values must be finite")
    in_region = np.zeros(mesh.n_vertices, dtype=bool)
    in_region[nodes] = True
    faces = mesh.faces[in_region[mesh.faces].all(axis=1)]
    if len(faces) == 0:
        raise ValueError("no face of the mesh has all three vertices in nodes")
    full = np.zeros(mesh.n_vertices)
    full[nodes] = vals
    used, local = np.unique(faces, return_inverse=True)
    local = local.reshape(faces.shape)
    xy = mesh.vertices[used, :2]
    tri = Triangulation(xy[:, 0], xy[:, 1], local)

    extent = mesh.bounds[1, :2] - mesh.bounds[0, :2]
    ratio = float(extent[1] / extent[0]) if extent[0] > 0 else 1.0
    fig = _figure(figsize=(7.0, min(max(7.0 * 0.8 * ratio + 1.4, 3.5), 9.0)))
    ax = fig.add_subplot()
    edges = _contour_edges(mesh)
    if len(edges):
        segs = mesh.vertices[edges][:, :, :2]
        ax.add_collection(LineCollection(segs, colors="0.5", linewidths=0.8, zorder=1))
    tpc = ax.tripcolor(
        tri, full[used], shading="gouraud", cmap=cmap, vmin=vmin, vmax=vmax, zorder=2
    )
    fig.colorbar(tpc, ax=ax, label=units_label, shrink=0.8)
    if scar_level is not None:
        level = float(scar_level)
        if not (math.isfinite(level) and level > 0):
            raise ValueError(f"scar_level must be a positive number, got {scar_level}")
        if full[used].max() > level:
            ax.tricontour(tri, full[used], levels=[level], colors="C3", linewidths=1.0, zorder=3)
            unit = units_label.rsplit("(", 1)[-1].rstrip(")") if "(" in units_label else ""
            ax.plot(
                [], [], color="C3", linewidth=1.0, label=f"scar outline: {level:.2g} {unit}".strip()
            )
            ax.legend(loc="lower center", fontsize=8)
    _insert_view(ax, mesh, medial_sign)
    ax.set_title(title)
    return _save(fig, path, dpi)


#: The scar is where the wear depth exceeds this fraction of its maximum (an assumption:
#: no standard defines the edge of a scar on a predicted depth field; 5 % keeps the
#: outline clear of the sub-micrometre depth that the edge of contact leaves).
SCAR_FRACTION = 0.05


def scar_level_mm(depth_mm: Sequence[float], fraction: float = SCAR_FRACTION) -> float | None:
    """The depth that outlines the wear scar: ``fraction`` of the maximum depth (mm); None
    when nothing wore."""
    d = _vector("depth_mm", depth_mm)
    top = float(d.max()) if d.size else 0.0
    return fraction * top if top > 0 else None


# ---- corroboration -------------------------------------------------------------------
def _positive(*arrays: np.ndarray) -> np.ndarray:
    """Mask of the entries finite and > 0 in every array (what log axes can show)."""
    ok = np.ones(len(arrays[0]), dtype=bool)
    for a in arrays:
        ok &= np.isfinite(a) & (a > 0)
    return ok


def _draw_predicted_vs_measured(
    ax,
    *,
    measured: np.ndarray,
    predicted: np.ndarray,
    low: np.ndarray | None,
    high: np.ndarray | None,
    sd: np.ndarray | None,
    labels: Sequence[str] | None,
    title: str,
    quantity: str,
    holdout: Mapping[str, Any] | None = None,
    legend: bool = True,
) -> None:
    """One log-log panel: points with measured SD (x) and predicted interval (y) bars,
    labels, the 1:1 line and the factor-2 band. Points that a log axis cannot show
    (non-positive or missing) are counted in the title. legend : draw the legend of the
    panel (:func:`_legend_entries` says what it lists)."""
    sets = [("fitted", measured, predicted, low, high, sd, labels, "o", "C0")]
    if holdout is not None and len(holdout.get("measured", ())):
        hm = _vector("holdout measured", holdout["measured"])
        sets.append(
            (
                "held out (predicted)",
                hm,
                _vector("holdout predicted", holdout["predicted"], len(hm)),
                _vector("holdout low", holdout.get("low"), len(hm)),
                _vector("holdout high", holdout.get("high"), len(hm)),
                _vector("holdout sd", holdout.get("sd"), len(hm)),
                holdout.get("labels"),
                "D",
                "C3",
            )
        )
    shown: list[float] = []
    hidden = 0
    for name, mx, py, lo, hi, sdv, names, marker, color in sets:
        ok = _positive(mx, py)
        hidden += int((~ok).sum())
        if not ok.any():
            continue
        x, y = mx[ok], py[ok]
        xerr = None if sdv is None else np.nan_to_num(sdv[ok], nan=0.0)
        yerr = None
        if lo is not None and hi is not None:
            # a log axis clips the lower bar at zero; NaN bounds draw no bar
            yerr = np.vstack(
                [np.nan_to_num(y - lo[ok], nan=0.0), np.nan_to_num(hi[ok] - y, nan=0.0)]
            ).clip(min=0.0)
        ax.errorbar(
            x, y, xerr=xerr, yerr=yerr, fmt=marker, color=color, ecolor="0.6", capsize=2,
            markersize=4, linestyle="none", label=name,
        )  # fmt: skip
        shown.extend(x.tolist() + y.tolist())
        if yerr is not None:
            shown.extend((y + yerr[1]).tolist())
        if names is not None:
            # plain texts shifted by 3 points: what annotate(xytext=(3, 3), textcoords=
            # "offset points") draws, without an Annotation's per-draw position updates
            shift = ax.transData + ScaledTranslation(3 / 72, 3 / 72, ax.figure.dpi_scale_trans)
            for xi, yi, label in zip(x, y, np.asarray(list(names), dtype=object)[ok], strict=True):
                ax.text(xi, yi, str(label), fontsize=5, transform=shift, clip_on=False)
    vals = np.asarray(shown, float)
    vals = vals[np.isfinite(vals) & (vals > 0)]
    lo_lim = float(vals.min()) / 1.5 if vals.size else 0.5
    hi_lim = float(vals.max()) * 1.5 if vals.size else 50.0
    line = np.array([lo_lim, hi_lim])
    ax.plot(line, line, "-", color="0.3", linewidth=1, label="1:1")
    ax.plot(line, 2 * line, "--", color="0.55", linewidth=0.8, label="x2 and /2")
    ax.plot(line, line / 2, "--", color="0.55", linewidth=0.8)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlim(lo_lim, hi_lim)
    ax.set_ylim(lo_lim, hi_lim)
    from matplotlib.ticker import FuncFormatter, LogLocator, NullLocator

    for axis in (ax.xaxis, ax.yaxis):
        # 1-2-5 ticks written as plain numbers: rates span one or two decades. No minor
        # ticks: the 1-2-5 grid reads well, and each minor tick is an object of its own
        # that matplotlib builds and measures (half the ticks' cost in the 11 panels)
        axis.set_major_locator(LogLocator(base=10.0, subs=(1.0, 2.0, 5.0)))
        axis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
        axis.set_minor_locator(NullLocator())
    ax.set_aspect("equal")
    ax.set_xlabel(f"measured {quantity}")
    ax.set_ylabel(f"predicted {quantity}")
    ax.grid(True, which="major", alpha=0.3)
    if legend:
        ax.legend(loc="upper left", fontsize=6)
    extra = f"\n{hidden} point(s) not positive, not shown" if hidden else ""
    # y given: the title sits on the axes (no ticks on top), without matplotlib's automatic
    # placement, which measures the axis' ticks at every draw
    ax.set_title(title + extra, fontsize=8, y=1.0)


def plot_predicted_vs_measured(
    path: str | os.PathLike | None,
    *,
    measured: Sequence[float],
    predicted: Sequence[float],
    labels: Sequence[str] | None,
    law: str,
    r2: float,
    spread: Sequence[float] | None = None,
    predicted_low: Sequence[float] | None = None,
    predicted_high: Sequence[float] | None = None,
    loo_r2: float | None = None,
    note: str | None = None,
    quantity: str = "wear rate (mm$^3$/Mc)",
    dpi: float = DEFAULT_DPI,
) -> Path:
    """Predicted against measured on log-log axes, the 1:1 line and the factor-2 lines.

    measured, predicted : (n,) values (mm^3/Mc for wear rates); points that are not
        positive cannot be shown on log axes and are counted in the title
    spread : (n,) measured spread (one SD), horizontal error bars
    predicted_low, predicted_high : (n,) interval of each prediction, vertical error bars
    labels : (n,) case names written next to the points, or None
    loo_r2 : leave-one-out R^2, shown before the in-sample R^2; note : a last title line
    """
    mx = _vector("measured", measured)
    py = _vector("predicted", predicted, len(mx))
    sd = None if spread is None else _vector("spread", spread, len(mx))
    lo = None if predicted_low is None else _vector("predicted_low", predicted_low, len(mx))
    hi = None if predicted_high is None else _vector("predicted_high", predicted_high, len(mx))
    if labels is not None and len(labels) != len(mx):
        raise ValueError(f"labels: expected {len(mx)} names, got {len(labels)}")
    fig = _figure(figsize=(5.6, 5.4))
    ax = fig.add_subplot()
    _draw_predicted_vs_measured(
        ax, measured=mx, predicted=py, low=lo, high=hi, sd=sd, labels=labels,
        title=_pvm_title(law, len(mx), r2, loo_r2, note), quantity=quantity,
    )  # fmt: skip
    return _save(fig, path, dpi)


def _fmt(x: float | None, spec: str = ".2f") -> str:
    return format(x, spec) if x is not None and math.isfinite(x) else "n/a"


def _pvm_title(law: str, n: int, r2: float, loo_r2: float | None, note: str | None) -> str:
    head = f"{law} (n = {n})"
    stats = f"R$^2$ = {_fmt(r2, '.3f')}"
    if loo_r2 is not None:
        stats = f"LOO R$^2$ = {_fmt(loo_r2, '.3f')}, in sample {stats}"
    return "\n".join([head, stats] + ([note] if note else []))


def _legend_entries(p: Mapping[str, Any]) -> tuple[str, ...]:
    """The entries of a panel's legend (as _draw_predicted_vs_measured draws them): each
    point set with a point a log axis can show, then the 1:1 and factor-2 lines."""
    mx = _vector("measured", p["measured"])
    sets = ["fitted"] if _positive(mx, _vector("predicted", p["predicted"], len(mx))).any() else []
    ho = p.get("holdout")
    if ho is not None and len(ho.get("measured", ())):
        hm = _vector("holdout measured", ho["measured"])
        if _positive(hm, _vector("holdout predicted", ho["predicted"], len(hm))).any():
            sets.append("held out (predicted)")
    return (*sets, "1:1", "x2 and /2")


def _panel_legends(panels: Sequence[Mapping[str, Any]]) -> list[bool]:
    """Which panels draw a legend: the first, and any whose entries differ from the
    first's (issue 15: the library's 11 panels had 11 copies of one legend, a sixth of the
    figure's CPU time; each panel still has its legend's entries explained)."""
    entries = [_legend_entries(p) for p in panels]
    return [k == 0 or e != entries[0] for k, e in enumerate(entries)]


def _panel_title_lines(p: Mapping[str, Any]) -> int:
    """Lines of a panel's title: the law, its subtitle and, when some point cannot be shown
    on log axes, the line that counts them (as _draw_predicted_vs_measured writes it)."""
    title = f"{p['law']}\n{p.get('subtitle', '')}".strip()
    mx = _vector("measured", p["measured"])
    hidden = not _positive(mx, _vector("predicted", p["predicted"], len(mx))).all()
    ho = p.get("holdout")
    if ho is not None and len(ho.get("measured", ())):
        hm = _vector("holdout measured", ho["measured"])
        hidden |= not _positive(hm, _vector("holdout predicted", ho["predicted"], len(hm))).all()
    return title.count("\n") + 1 + int(hidden)


def plot_predicted_vs_measured_panels(
    path: str | os.PathLike | None,
    *,
    panels: Sequence[Mapping[str, Any]],
    title: str,
    quantity: str = f"wear rate ({RATE_UNITS})",
    dpi: float = DEFAULT_DPI,
    split: bool = False,
) -> Path:
    """One log-log predicted-against-measured panel per law (see plot_predicted_vs_measured).

    panels : each ``{"law", "measured", "predicted", "low", "high", "sd", "labels",
        "subtitle"}`` (arrays (n,), mm^3/Mc) and optionally ``"holdout": {"measured",
        "predicted", "low", "high", "sd", "labels"}``, held-out cases drawn as diamonds
    title : the figure's title (for example the material family and the ranking note)
    split : render the lower rows of panels in a forked process at the same time (a PNG
        path, Linux, more than one row; else drawn here): the same file bytes
        (:func:`_save_panels_split`)
    """
    if split and path is not None and Path(path).suffix.lower() == ".png":
        return _save_panels_split(Path(path), panels=panels, title=title, quantity=quantity,
                                  dpi=dpi)  # fmt: skip
    fig, _, _ = _panels_figure(panels, title, quantity)
    return _save(fig, path, dpi)


def _panels_figure(panels, title: str, quantity: str, part: int | None = None):
    """(figure, the part of each cell (:func:`_cell_parts`), each cell's (left, top, right,
    bottom) in inches from the figure's top left corner, the first cell's top below the
    title band). part : draw only the cells of this part (and the title for part 0)."""
    if not panels:
        raise ValueError("panels: at least one panel is needed")
    import textwrap

    cols = min(4, len(panels))
    rows = math.ceil(len(panels) / cols)
    head = textwrap.wrap(title, 40 * cols)
    # a fixed layout (issue 15): the constrained one measured every text of the 11 panels
    # several times and took most of a cold study's figure time. Inches: a square log-log
    # box per cell, room left for the tick labels and the y label, below for the x label,
    # above for the panel's three title lines, and a band on top for the figure's title.
    cell_w, cell_h = PANEL_CELL_IN
    left, right, bottom, top = PANEL_MARGINS_IN
    box = min(cell_w - left - right, cell_h - bottom - top)
    # a title of more than three lines (a long subtitle, the count of points a log axis
    # cannot show) gets its room in every row
    lines = max(_panel_title_lines(p) for p in panels)
    extra_in = PANEL_TITLE_LINE_IN * max(0, lines - 3)
    cell_h += extra_in
    head_h = PANEL_HEAD_IN + PANEL_HEAD_LINE_IN * len(head)
    width, height = cell_w * cols, cell_h * rows + head_h
    fig = _figure(figsize=(width, height), layout=None)
    parts = _cell_parts(rows, cols)
    axes = {}
    cells = []
    for k in range(rows * cols):
        r, c = divmod(k, cols)
        cells.append((c * cell_w, head_h + r * cell_h, (c + 1) * cell_w, head_h + (r + 1) * cell_h))
        if part is not None and parts[k] != part:
            continue
        x0 = c * cell_w + left
        y0 = height - head_h - (r + 1) * cell_h + bottom
        axes[k] = fig.add_axes((x0 / width, y0 / height, box / width, box / height))
    legends = _panel_legends(panels)
    for k, p in enumerate(panels):
        if k not in axes:
            continue
        ax = axes[k]
        mx = _vector("measured", p["measured"])
        n = len(mx)

        def opt(key, n=n, p=p):
            return None if p.get(key) is None else _vector(key, p[key], n)

        labels = p.get("labels")
        if labels is not None and len(labels) != n:
            raise ValueError(f"labels: expected {n} names, got {len(labels)}")
        _draw_predicted_vs_measured(
            ax, measured=mx, predicted=_vector("predicted", p["predicted"], n),
            low=opt("low"), high=opt("high"), sd=opt("sd"), labels=labels,
            title=f"{p['law']}\n{p.get('subtitle', '')}".strip(), quantity=quantity,
            holdout=p.get("holdout"), legend=legends[k],
        )  # fmt: skip
    for k, ax in axes.items():
        if k >= len(panels):
            ax.set_axis_off()
    if part in (None, 0):
        fig.suptitle("\n".join(head), fontsize=10, y=1.0 - PANEL_HEAD_TOP_IN / height, va="top")
    return fig, parts, cells


def _cell_parts(rows: int, cols: int) -> list[int]:
    """Which process draws each cell when the figure is drawn in two: part 0 (with the
    figure title and the PNG's encoding) the first rows ``rows // 2`` (at least one), part
    1 the rest. Whole rows: point labels near a box's right edge reach into the next cell
    of their row."""
    first = max(1, rows // 2)
    return [0 if k // cols < first else 1 for k in range(rows * cols)]


def _render(fig: Figure, dpi: float) -> np.ndarray:
    """RGBA pixels (h, w, 4) of the figure, as savefig at ``dpi`` draws them."""
    fig.set_dpi(dpi)
    fig.canvas.draw()
    return np.array(fig.canvas.buffer_rgba())


def _part_mask(shape, cells, parts, part: int, dpi: float) -> np.ndarray:
    """(h, w) bool: the pixels of the cells of ``part`` (and the title band for part 0);
    a row's cells span the figure's width."""
    h, w = shape[:2]
    mask = np.zeros((h, w), dtype=bool)
    if part == 0:
        mask[: int(round(cells[0][1] * dpi)), :] = True
    for k, (x0, y0, x1, y1) in enumerate(cells):
        if parts[k] == part:
            r0, r1 = int(round(y0 * dpi)), int(round(y1 * dpi))
            c0, c1 = int(round(x0 * dpi)), int(round(x1 * dpi))
            mask[r0:r1, c0:c1] = True
    return mask


def _row_split(mask: np.ndarray) -> int | None:
    """r when the (h, w) mask is exactly the whole rows [r:], else None."""
    rows = mask[:, 0]
    r = int(np.argmax(rows)) if rows.any() else mask.shape[0]
    if rows[:r].any() or not rows[r:].all() or not (mask == rows[:, None]).all():
        return None
    return r


def _child_part(conn, panels, title, quantity, dpi) -> None:
    """Render part 1 and send it: when it is the rows [r:] of the figure (the layout's
    whole rows), only those rows, with whether every pixel above them is the figure's
    background (checked here, while the parent renders its part); else every pixel."""
    try:
        fig, parts, cells = _panels_figure(panels, title, quantity, part=1)
        rgba = _render(fig, dpi)
        r = _row_split(_part_mask(rgba.shape, cells, parts, 1, dpi))
        if r is None or r == 0:
            conn.send(("full", rgba.shape, rgba.tobytes()))
        else:
            background = rgba[0, 0]
            clean = bool((rgba[:r] == background).all())
            conn.send(("rows", rgba.shape, r, clean, background.tobytes(), rgba[r:].tobytes()))
    except BaseException:  # noqa: BLE001 - the parent draws the whole figure itself
        conn.send(None)
    finally:
        conn.close()


def _save_panels_split(path: Path, *, panels, title, quantity, dpi) -> Path:
    """The panel figure rendered in two processes at once (issue 15: it was the last
    seconds of a cold corroborate, on one core while the other idled): this process draws
    the first rows of panels and the title, a forked child the other rows
    (:func:`_cell_parts`); the two pixel buffers are joined row by row and written as
    savefig writes a PNG. Each part must have drawn nothing outside its own rows (checked
    on every pixel: then the join is the figure drawn whole, bit for bit); otherwise, or
    where fork is unavailable, there is one row of panels only or the child fails, the
    figure is drawn whole here."""
    import multiprocessing
    import sys

    from matplotlib.image import imsave

    if not sys.platform.startswith("linux") or len(panels) <= 4:  # one row (cols <= 4)
        fig, _, _ = _panels_figure(panels, title, quantity)
        return _save(fig, path, dpi)
    ctx = multiprocessing.get_context("fork")
    recv, send = ctx.Pipe(duplex=False)
    child = ctx.Process(target=_child_part, args=(send, panels, title, quantity, dpi))
    child.start()
    send.close()
    try:
        fig, parts, cells = _panels_figure(panels, title, quantity, part=0)
        mine = _render(fig, dpi)
        try:
            got = recv.recv()
        except (EOFError, OSError):
            got = None
    finally:
        recv.close()
        child.join()
    joined = None
    background = mine[0, 0]  # the figure's face: no text reaches a corner
    if got is not None and tuple(got[1]) == mine.shape:
        own = _part_mask(mine.shape, cells, parts, 0, dpi)
        if got[0] == "rows":
            # the parts are whole rows (the usual case): the child checked its rows above
            # r; only its rows below r came through the pipe, and they replace this part's
            # background there (slices, no full-size masks: this join is on the critical
            # path, after both parts rendered)
            _, _, r, clean, child_background, tail = got
            if (
                clean
                and child_background == background.tobytes()
                and _row_split(~own) == r
                and (mine[r:] == background).all()
            ):
                mine[r:] = np.frombuffer(tail, dtype=np.uint8).reshape(mine[r:].shape)
                joined = mine
        else:
            other = np.frombuffer(got[2], dtype=np.uint8).reshape(mine.shape)
            if (
                (mine[~own] == background).all()
                and (other[own] == background).all()
                and (other[0, 0] == background).all()
            ):
                joined = np.where(own[..., None], mine, other)
    if joined is None:  # drawn whole: the parts overlapped, or the child failed
        fig, _, _ = _panels_figure(panels, title, quantity)
        return _save(fig, path, dpi)
    with atomic_path(path, keep_suffix=True) as tmp:
        imsave(tmp, joined, format="png", origin="upper", dpi=dpi)
    return path


def plot_influence(
    path: str | os.PathLike | None,
    *,
    cases: Sequence[str],
    laws: Sequence[str],
    constant_change_pct,
    loo_r2_change,
    variance_share: Sequence[float],
    title: str,
    dpi: float = DEFAULT_DPI,
) -> Path:
    """What leaving each case out does to every law's fit.

    cases : (n,) case names; laws : (L,) law names
    constant_change_pct : (L, n) change of the fitted constant, % (NaN: not in that fit)
    loo_r2_change : (L, n) change of leave-one-out R^2 (R^2 without the case - with it)
    variance_share : (n,) the case's share of the measured variance (0..1)
    """
    n, nl = len(cases), len(laws)
    dk = np.asarray(constant_change_pct, float).reshape(nl, n)
    dr = np.asarray(loo_r2_change, float).reshape(nl, n)
    share = _vector("variance_share", variance_share, n)
    width, height = 11.0, max(3.0, 0.32 * n + 1.6)
    fig = _figure(figsize=(width, height), layout=None)
    ax_k, ax_r, ax_v = fig.subplots(1, 3, sharey=True, width_ratios=INFLUENCE_RATIOS)
    _place_influence(fig, (ax_k, ax_r, ax_v), [str(c) for c in cases], width, height, dpi)
    y = np.arange(n)
    markers = "os^vD<>phX*"
    for i, law in enumerate(laws):
        offset = (i - (nl - 1) / 2) * min(0.1, 0.8 / max(nl, 1))
        style = dict(marker=markers[i % len(markers)], color=f"C{i % 10}", ls="none", ms=4)
        ax_k.plot(dk[i], y + offset, label=law, **style)
        ax_r.plot(dr[i], y + offset, **style)
    for ax in (ax_k, ax_r):
        ax.axvline(0.0, color="0.3", linewidth=0.8)
        ax.grid(True, axis="x", alpha=0.3)
    ax_k.set_yticks(y, [str(c) for c in cases], fontsize=7)
    ax_k.invert_yaxis()
    ax_k.set_xlabel("change of fitted constant when left out (%)")
    ax_r.set_xlabel("change of leave-one-out R\u00b2 when left out")
    ax_v.barh(y, 100.0 * np.nan_to_num(share), color="0.6")
    ax_v.set_xlabel("share of variance (%)")
    ax_v.grid(True, axis="x", alpha=0.3)
    ax_k.legend(fontsize=6, loc="best")
    fig.suptitle(title, fontsize=10, y=1.0 - INFLUENCE_TOP_GAP_IN / height, va="top")
    return _save(fig, path, dpi)


#: The influence figure's fixed layout (issue 15: the constrained layout measured every
#: text several times, 40 % of the figure's CPU time): widths of the three panels, inches
#: below the boxes (tick labels and one x label of 10 pt), above them (the title's line),
#: right of them, between them (half a tick label each side), the title's gap to the top,
#: and past the longest case name (the tick and its pad)
INFLUENCE_RATIOS = (1.2, 1.2, 0.7)
INFLUENCE_MARGINS_IN = {"bottom": 0.55, "top": 0.42, "right": 0.25, "gap": 0.4}
INFLUENCE_TOP_GAP_IN = 0.08
INFLUENCE_LABEL_PAD_IN = 0.2


def _place_influence(fig, axes, cases: Sequence[str], width: float, height: float, dpi) -> None:
    """Place the influence figure's three boxes: room on the left for the longest case name
    (measured at 7 pt, the y tick labels' size, at the dpi the file is written with), the
    margins of INFLUENCE_MARGINS_IN."""
    from matplotlib.font_manager import FontProperties

    fig.set_dpi(dpi)
    renderer = fig.canvas.get_renderer()
    prop = FontProperties(size=7)
    label_in = (
        max((renderer.get_text_width_height_descent(c, prop, False)[0] for c in cases), default=0.0)
        / fig.dpi
    )
    m = INFLUENCE_MARGINS_IN
    left = label_in + INFLUENCE_LABEL_PAD_IN
    span = width - left - m["right"] - m["gap"] * (len(axes) - 1)
    box_h = height - m["bottom"] - m["top"]
    x = left
    for ax, ratio in zip(axes, INFLUENCE_RATIOS, strict=True):
        w = span * ratio / sum(INFLUENCE_RATIOS)
        ax.set_position((x / width, m["bottom"] / height, w / width, box_h / height))
        x += w + m["gap"]


# ---- sweeps --------------------------------------------------------------------------
def plot_histogram(
    path: str | os.PathLike,
    *,
    values: Sequence[float],
    label: str,
    bins: int | None = None,
    title: str | None = None,
    dpi: float = DEFAULT_DPI,
) -> Path:
    """Histogram of sweep results with the mean and the 5-95 % range marked.

    bins : default ceil(sqrt(n)) within 5..30 (30 bins for 10 samples are mostly empty)

    Non-finite values are left out and counted in the title. Counts are whole numbers, so
    the count axis has integer ticks only.
    """
    v = _vector("values", values)
    ok = np.isfinite(v)
    v_ok = v[ok]
    fig = _figure()
    ax = fig.add_subplot()
    ax.yaxis.set_major_locator(MaxNLocator(integer=True))
    if v_ok.size:
        if bins is None:
            bins = int(np.clip(math.ceil(math.sqrt(v_ok.size)), 5, 30))
        ax.hist(v_ok, bins=bins, color="C0", alpha=0.8, edgecolor="white")
        mean = float(v_ok.mean())
        p5, p95 = np.percentile(v_ok, [5, 95])
        ax.axvline(mean, color="C3", label=f"mean {mean:.4g}")
        ax.axvspan(p5, p95, color="C1", alpha=0.15, label=f"5-95 %: {p5:.4g} - {p95:.4g}")
        ax.legend(loc="upper right", fontsize=8)
    ax.set_xlabel(label)
    ax.set_ylabel("count")
    dropped = int((~ok).sum())
    head = title if title is not None else f"distribution of {label}"
    extra = f", {dropped} non-finite left out" if dropped else ""
    ax.set_title(_wrapped(f"{head} (n = {v_ok.size}{extra})"))
    return _save(fig, path, dpi)


def plot_tornado(
    path: str | os.PathLike,
    *,
    names: Sequence[str],
    correlations: Sequence[float],
    title: str,
    xlabel: str = "rank correlation with wear rate",
    dpi: float = DEFAULT_DPI,
) -> Path:
    """Horizontal bars of input-output correlations, the strongest at the top.

    Non-finite correlations (for example a constant input) are shown as "n/a". The x range
    leaves room for the value written past a bar of +-1, and a long title is wrapped, so
    no text leaves the figure.
    """
    c = _vector("correlations", correlations, len(names))
    key = np.where(np.isfinite(c), np.abs(c), -1.0)
    order = np.argsort(key, kind="stable")  # weakest first: barh draws bottom-up
    fig = _figure(figsize=(6.4, max(2.4, 0.45 * len(names) + 1.4)))
    ax = fig.add_subplot()
    shown = np.nan_to_num(c[order], nan=0.0, posinf=0.0, neginf=0.0)
    colors = ["C3" if v > 0 else "C0" for v in shown]
    ypos = np.arange(len(order))
    ax.barh(ypos, shown, color=colors)
    ax.set_yticks(ypos, [str(names[i]) for i in order])
    for y, i, v in zip(ypos, order, shown, strict=True):
        text = f"{c[i]:+.2f}" if np.isfinite(c[i]) else "n/a"
        ax.text(
            v + (0.02 if v >= 0 else -0.02),
            y,
            text,
            va="center",
            ha="left" if v >= 0 else "right",
            fontsize=8,
        )
    ax.axvline(0.0, color="0.3", linewidth=0.8)
    # a "+1.00" label starts at 1.02 and is about 0.25 wide in these units at 8 pt
    ax.set_xlim(-TORNADO_XLIM, TORNADO_XLIM)
    ax.set_xticks([-1.0, -0.5, 0.0, 0.5, 1.0])
    ax.set_xlabel(xlabel)
    ax.grid(True, axis="x", alpha=0.3)
    ax.set_title(_wrapped(title))
    return _save(fig, path, dpi)
