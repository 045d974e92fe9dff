"""What the theory and the reference path say, drawn over a figure of ``jaxsim plot``.

Lemma 2's L·τ = π/2 and the exact boundary of the forward-Euler scheme at the file's dt: a
curve where one axis is a delay and the other an observer gain (:func:`on_map`,
:func:`on_edge`), else a line at the fixed partner — L = π/(2τ) on a gain axis at the file's
τ, τ = π/(2L) on the ``tau`` axis at its largest gain. On an actuator limit ``v_max`` or
``w_max``, the path's top speed or yaw rate over the run (:func:`jaxsim.analysis.theory
.path_extremes`). Lines carry a contrasting outline (:func:`jaxsim.analysis.figstyle.halo`)
so that they read on any colour of a map and in the legend.
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from . import figstyle as S
from . import theory

DELAYS = ("tau", "tau_max")
GAINS = ("L", "L1", "L2", "L3")
PATH_KEYS = ("eight_A", "eight_omega", "circle_R", "circle_omega")
LEMMA2 = {"color": "k", "ls": "-", "lw": 1.6}
EULER = {"color": "white", "ls": "--", "lw": 1.6}
REFERENCE = {"v_max": {"color": "#D55E00", "ls": "-.", "lw": 1.6},
             "w_max": {"color": "#CC79A7", "ls": "-.", "lw": 1.6}}


def pair(a: str, b: str) -> tuple[str, str] | None:
    """(delay, gain) when one of the names is a delay and the other an observer gain."""
    names = {a, b}
    delay = next((x for x in DELAYS if x in names), None)
    gain = next((x for x in GAINS if x in names), None)
    return (delay, gain) if delay and gain else None


def line_style(style: Mapping[str, Any]) -> dict[str, Any]:
    return {**style, "path_effects": S.halo(style["color"])}


def _euler_label(dt: float) -> str:
    return f"exact boundary of forward Euler, dt = {dt:g} s"


def marks(attrs: Mapping[str, Any], name: str, other: str | None = None) -> list:
    """The values on axis ``name`` that the theory or the path single out, as (value, style,
    label) (module docstring); none on a gain or delay axis whose partner is ``other``, the
    other axis (:func:`on_map` draws the curve then)."""
    out: list = []
    dt = float(attrs["dt"]) if "dt" in attrs else None
    if name in GAINS and other not in DELAYS and "tau" in attrs:
        tau = float(attrs["tau"])
        if tau > 0:
            out.append((theory.continuous_boundary() / tau, LEMMA2,
                        rf"$L\tau = \pi/2$ at tau = {S.fmt(tau)} s (Lemma 2)"))
            if dt:
                out.append((float(theory.euler_boundary_L(tau, dt)), EULER, _euler_label(dt)))
    elif name == "tau" and other not in GAINS and (
            "L" in attrs or all(g in attrs for g in GAINS[1:])):
        # the largest gain: its channel is the first to cross (an `L` axis sets all three)
        L = max(float(attrs.get("L", attrs.get(g))) for g in GAINS[1:])
        if L > 0:
            out.append((theory.continuous_boundary() / L, LEMMA2,
                        rf"$L\tau = \pi/2$ at L = {S.fmt(L)} 1/s (Lemma 2)"))
            if dt:
                out.append((float(theory.euler_boundary_tau(L, dt)), EULER, _euler_label(dt)))
    elif name in REFERENCE and "trajectory" in attrs:
        path = {k: attrs[k] for k in PATH_KEYS if k in attrs}
        top = theory.path_extremes(str(attrs["trajectory"]), path,
                                   float(attrs.get("duration", 20.0)))
        if name == "v_max":
            out.append((top.v_max, REFERENCE[name],
                        f"top speed of the path, max v_r = {top.v_max:.3g} m/s"))
        else:
            out.append((top.w_max, REFERENCE[name],
                        f"top yaw rate of the path, max |w_r| = {top.w_max:.3g} rad/s"))
    return [m for m in out if np.isfinite(m[0])]


def on_map(ax, attrs: Mapping[str, Any], x: tuple[str, S.Scale], y: tuple[str, S.Scale]):
    """Over a map with axes ``x`` and ``y`` (name, scale): the boundary curves when one is a
    delay and the other a gain, else the lines of :func:`marks` on each axis that fall on
    the map; drawn through the axes' scales."""
    (x_name, sx), (y_name, sy) = x, y
    p = pair(x_name, y_name)
    if p is not None and sx.numeric and sy.numeric:
        delay = p[0]
        st = sx if x_name == delay else sy
        v = st.values.astype(float)
        lo, hi = (v.min() / 2, v.max() * 2) if st.kind == "log" else (
            v.min() - (np.ptp(v) or 1.0), v.max() + (np.ptp(v) or 1.0))
        tau = np.linspace(max(lo, 1e-4), hi, 800)
        curves = [(theory.continuous_boundary() / tau, LEMMA2, r"$L\tau = \pi/2$ (Lemma 2)")]
        dt = float(attrs["dt"]) if "dt" in attrs else None
        if dt:
            curves.append((theory.euler_boundary_L(tau, dt), EULER, _euler_label(dt)))
        for L, style, text in curves:
            px, py = (tau, L) if x_name == delay else (L, tau)
            ax.plot(sx.pos(px), sy.pos(py), label=text, **line_style(style))
        return
    for name, s, line in ((x_name, sx, ax.axvline), (y_name, sy, ax.axhline)):
        if not s.numeric:
            continue
        other = y_name if name == x_name else x_name
        lo, hi = sorted(s.edges()[[0, -1]])
        for value, style, text in marks(attrs, name, other):
            if lo <= s.pos(value) <= hi:  # a line off the map is not drawn, nor listed
                line(float(s.pos(value)), label=text, **line_style(style))


def on_cut(ax, attrs: Mapping[str, Any], name: str, x: np.ndarray) -> None:
    """The :func:`marks` of axis ``name`` on a line over grid values ``x`` (a 1-D cut, an
    edge), as vertical lines; the x range is the grid's, widened to show a mark that lies
    within one grid span of it (others are left out)."""
    log = ax.get_xscale() == "log"
    w = np.log(x) if log else x
    lo, hi = float(w.min()), float(w.max())
    span = hi - lo or 1.0
    for value, style, text in marks(attrs, name):
        if log and value <= 0:
            continue
        wv = float(np.log(value) if log else value)
        if lo - span <= wv <= hi + span:
            ax.axvline(value, label=text, **line_style(style))
            lo, hi = min(lo, wv), max(hi, wv)
    m = 0.05 * (hi - lo or 1.0)
    ends = np.array([lo - m, hi + m])
    ax.set_xlim(*(np.exp(ends) if log else ends))


def on_edge(ax, name: str, x: np.ndarray, dt: float | None) -> None:
    """Lemma 2's L·τ = π/2 and the exact forward-Euler boundary at ``dt``, drawn in an edge's
    own axes over its base axis ``name`` (grid values ``x``): L over τ (an L-edge per delay)
    or τ over L (a delay-edge per gain)."""
    grid = np.linspace(max(float(x.min()), 1e-4), float(x.max()), 400)
    ax.plot(grid, theory.continuous_boundary() / grid, "k-", lw=1.2,
            label=r"$L\tau = \pi/2$ (Lemma 2)")
    if not dt:
        return
    crit = (theory.euler_boundary_L(grid, dt) if name in DELAYS
            else theory.euler_boundary_tau(grid, dt))
    ax.plot(grid, crit, "k--", lw=1.2, label=_euler_label(dt))
