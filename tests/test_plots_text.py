"""The figures' text renderer (issue 15): each plain text drawn as one bitmap, kept for
reuse, instead of matplotlib 3.11's glyph-by-glyph rendering; and the panel figure's one
legend."""

from __future__ import annotations

import numpy as np
import pytest

from adaptive_wear.writers import plots


def _ink(text: str, *, fast: bool, size: float = 8.0, rotation: float = 0.0, dpi=150):
    """(h, w) darkness 0..1 of ``text`` drawn alone on a white figure."""
    old = plots._FAST_TEXT
    plots._FAST_TEXT = fast
    try:
        fig = plots._figure(figsize=(3.0, 3.0), layout=None)
        fig.text(0.5, 0.5, text, fontsize=size, rotation=rotation, ha="center", va="center")
        fig.set_dpi(dpi)
        fig.canvas.draw()
        rgba = np.asarray(fig.canvas.buffer_rgba(), dtype=float)
    finally:
        plots._FAST_TEXT = old
    return 1.0 - rgba[..., :3].mean(axis=2) / 255.0


def _box(ink: np.ndarray) -> tuple[int, int, int, int]:
    rows = np.flatnonzero(ink.max(axis=1) > 0.05)
    cols = np.flatnonzero(ink.max(axis=0) > 0.05)
    return rows[0], rows[-1], cols[0], cols[-1]


@pytest.mark.parametrize(
    "text, size, rotation",
    [
        ("kretzer2011_uka_mobile_lateral", 5.0, 0.0),
        ("measured wear rate (mm\u00b3/Mc)", 10.0, 0.0),
        ("predicted wear rate (mm\u00b3/Mc)", 10.0, 90.0),
        ("LOO R\u00b2 -0.26 [-1.98, 0.29], R\u00b2 -0.07", 8.0, 0.0),
        ("20", 10.0, 0.0),
        ("two\nlines", 8.0, 0.0),
    ],
)
def test_text_drawn_as_one_bitmap_matches_matplotlibs_glyphs(text, size, rotation):
    # matplotlib's own renderer places each glyph at its subpixel position; one bitmap
    # per text puts them on whole pixels: the same text in the same place, the ink box
    # within a pixel or two and the total ink within a few per cent
    ref = _ink(text, fast=False, size=size, rotation=rotation)
    new = _ink(text, fast=True, size=size, rotation=rotation)
    assert ref.sum() > 20.0  # something was drawn
    assert np.abs(np.subtract(_box(new), _box(ref))).max() <= 2
    assert new.sum() == pytest.approx(ref.sum(), rel=0.06)
    # and not the same as another text: the comparison can tell texts apart
    other = _ink(text[::-1] + "x", fast=True, size=size, rotation=rotation)
    assert np.abs(other - new).sum() > 0.2 * ref.sum()


def test_kept_bitmaps_give_the_same_pixels_as_fresh_ones():
    plots._TEXT_CACHE.clear()
    fresh = _ink("dreyer2023_iso 12.5", fast=True, size=5.0)
    assert plots._TEXT_CACHE  # the text's bitmap was kept
    kept = _ink("dreyer2023_iso 12.5", fast=True, size=5.0)
    assert np.array_equal(fresh, kept)
    # another size or dpi is another bitmap, not the kept one
    bigger = _ink("dreyer2023_iso 12.5", fast=True, size=10.0)
    assert _box(bigger)[3] - _box(bigger)[2] > 1.5 * (_box(kept)[3] - _box(kept)[2])
    finer = _ink("dreyer2023_iso 12.5", fast=True, size=5.0, dpi=300)
    assert finer.shape[0] == 2 * kept.shape[0]
    assert finer.sum() == pytest.approx(4.0 * kept.sum(), rel=0.15)


def test_mathtext_still_drawn_by_matplotlib():
    plots._TEXT_CACHE.clear()
    ink = _ink(r"$R^2$ mm$^3$", fast=True, size=10.0)
    assert ink.sum() > 10.0
    assert not any(r"$R^2$ mm$^3$" in key for key in plots._TEXT_CACHE)


def _panel(k: int, *, holdout: bool = False) -> dict:
    m = np.array([1.7, 3.0, 8.0, 24.0])
    p = {
        "law": f"law_{k}",
        "measured": m,
        "predicted": m * (1.0 + 0.1 * k),
        "low": m / 2,
        "high": m * 2,
        "sd": m / 10,
        "labels": list("abcd"),
        "subtitle": "n = 4",
    }
    if holdout:
        p["holdout"] = {
            "measured": [5.0],
            "predicted": [6.0],
            "low": [3.0],
            "high": [9.0],
            "sd": [0.5],
            "labels": ["h"],
        }
    return p


def test_panel_figure_draws_one_legend_unless_a_panel_shows_other_entries():
    panels = [_panel(k, holdout=(k == 4)) for k in range(6)]
    fig = plots.plot_predicted_vs_measured_panels(None, panels=panels, title="t")
    axes = [ax for ax in fig.axes if ax.axison]
    with_legend = [k for k, ax in enumerate(axes) if ax.get_legend() is not None]
    assert with_legend == [0, 4]
    texts = [t.get_text() for t in axes[4].get_legend().get_texts()]
    assert "held out (predicted)" in texts
    first = [t.get_text() for t in axes[0].get_legend().get_texts()]
    assert sorted(first) == sorted(plots._legend_entries(panels[1]))
    # every panel without a legend lists what the first panel's legend explains
    for k in range(6):
        if k not in with_legend:
            assert plots._legend_entries(panels[k]) == plots._legend_entries(panels[0])


@pytest.mark.parametrize("n, long", [(3, ""), (13, ""), (24, "_with_a_much_longer_case_name")])
def test_influence_layout_keeps_case_names_labels_and_title_inside(n, long):
    # the fixed layout of the influence figure: room for the longest case name on the
    # left, the x labels below, the title above, nothing outside the figure or overlapping
    cases = [f"case{k:02d}" + (long if k == 1 else "") for k in range(n)]
    laws = ["archard", "sliding", "aab"]
    rng = np.random.default_rng(3)
    fig = plots.plot_influence(
        None, cases=cases, laws=laws, constant_change_pct=rng.normal(0, 40, (3, n)),
        loo_r2_change=rng.normal(0, 1, (3, n)), variance_share=rng.random(n) / n,
        title="conventional polyethylene: each case left out of the fit",
    )  # fmt: skip
    fig.set_dpi(plots.DEFAULT_DPI)
    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    box = fig.bbox
    ax_k, ax_r, ax_v = fig.axes
    names = [t for t in ax_k.get_yticklabels() if t.get_text()]
    assert [t.get_text() for t in names] == cases
    for t in names:
        e = t.get_window_extent(r)
        assert e.x0 >= box.x0 + 1 and e.x1 < ax_k.get_window_extent(r).x0
    sup = fig._suptitle.get_window_extent(r)
    assert sup.y1 <= box.y1 and sup.y0 > max(ax.get_window_extent(r).y1 for ax in fig.axes)
    for left, right in ((ax_k, ax_r), (ax_r, ax_v)):
        assert left.get_tightbbox(r).x1 < right.get_tightbbox(r).x0 + 1  # no overlap
    for ax in fig.axes:
        tight = ax.get_tightbbox(r)
        assert tight.x0 >= box.x0 - 1 and tight.x1 <= box.x1 + 1 and tight.y0 >= box.y0 - 1


def test_another_font_chosen_by_rcparams_is_not_the_kept_bitmap():
    import matplotlib

    plots._TEXT_CACHE.clear()
    sans = _ink("iiii WWWW", fast=True, size=10.0)
    with matplotlib.rc_context({"font.sans-serif": ["DejaVu Sans Mono"]}):
        mono = _ink("iiii WWWW", fast=True, size=10.0)
        ref = _ink("iiii WWWW", fast=False, size=10.0)
    # monospaced: the i's as wide as the W's, so the text is wider than in DejaVu Sans
    assert np.abs(mono - sans).sum() > 0.2 * sans.sum()
    assert np.abs(np.subtract(_box(mono), _box(ref))).max() <= 2
