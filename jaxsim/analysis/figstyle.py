"""How the figures of ``jaxsim plot`` read: the scale of a grid axis, tick labels that never
overlap, log colour bars in plain numbers, one legend below the panels, and the subtitle that
says what is fixed.

A grid axis is drawn as a :class:`Scale`: ``linear`` (evenly spaced values), ``log`` (a
geometric grid) or ``category`` (text values, and uneven numeric grids such as 0, 0.003, 0.01,
…: one evenly spaced cell per value, labelled with it). A category axis still places numbers
(a theory line, a reference value, an edge) by :meth:`Scale.pos`, piecewise linear between the
cells, so that a line drawn at a value falls between the cells that bracket it.
"""

from __future__ import annotations

import textwrap
from dataclasses import dataclass
from typing import Any, Iterable, Mapping

import numpy as np

from ..model import params as P
from .summary import differs

OUTLINE = 3.2  # line width of the halo behind a theory or reference line


def fmt(v, digits: int = 4) -> str:
    """A value as plain text: numbers to ``digits`` significant digits, the rest as str."""
    if isinstance(v, (bool, np.bool_)):
        return str(v)
    if isinstance(v, (float, int, np.floating, np.integer)):
        text = f"{float(v):.{digits}g}"
        return f"{float(v):.0f}" if "e+" in text and abs(float(v)) < 1e7 else text
    return v.decode() if isinstance(v, bytes) else str(v)


def even(v: np.ndarray) -> bool:
    d = np.diff(np.asarray(v, float))
    return bool(len(d) == 0 or np.allclose(d, d[0], rtol=1e-6))


def geometric(v: np.ndarray) -> bool:
    v = np.asarray(v)
    if v.dtype.kind == "O" or len(v) < 3 or np.any(v <= 0):
        return False
    d = np.diff(np.log(v.astype(float)))
    return bool(np.allclose(d, d[0], rtol=1e-6))


def log_line_axis(values) -> bool:
    """For a line over a numeric axis (a 1-D cut, an edge): log when the values are
    geometric, or positive, uneven and spanning a decade (15, 30, …, 1000 Hz)."""
    v = np.asarray(values)
    if v.dtype.kind == "O" or len(v) < 3 or np.any(v <= 0):
        return False
    return geometric(v) or (not even(v) and float(v.max() / v.min()) >= 10)


@dataclass(frozen=True)
class Scale:
    """How a grid axis of a map is drawn (module docstring)."""

    kind: str  # "linear", "log" or "category"
    values: np.ndarray

    @property
    def numeric(self) -> bool:
        return self.values.dtype.kind != "O"

    def pos(self, x) -> np.ndarray:
        """Where the value(s) ``x`` are drawn: themselves, or on a category axis the cell
        index, interpolated between cells and extended by the end steps beyond them."""
        x = np.asarray(x, float)
        if self.kind != "category":
            return x
        v = self.values.astype(float)
        if len(v) < 2:
            return np.zeros_like(x)
        out = np.interp(x, v, np.arange(len(v), dtype=float))
        out = np.where(x < v[0], (x - v[0]) / (v[1] - v[0]), out)
        return np.where(x > v[-1], len(v) - 1 + (x - v[-1]) / (v[-1] - v[-2]), out)

    def centres(self) -> np.ndarray:
        if self.kind == "category":
            return np.arange(len(self.values), dtype=float)
        return self.values.astype(float)

    def edges(self) -> np.ndarray:
        """Cell edges for pcolormesh: midpoints, geometric on a log scale."""
        if self.kind == "category":
            return np.arange(len(self.values) + 1) - 0.5
        v = self.values.astype(float)
        if len(v) == 1:
            return np.array([v[0] - 0.5, v[0] + 0.5]) if v[0] == 0 else v[0] * np.array([0.8, 1.2])
        w = np.log(v) if self.kind == "log" else v
        mid = (w[1:] + w[:-1]) / 2
        e = np.concatenate([[w[0] - (mid[0] - w[0])], mid, [w[-1] + (w[-1] - mid[-1])]])
        return np.exp(e) if self.kind == "log" else e

    def apply(self, ax, which: str) -> None:
        """Scale and ticks of ``ax``'s ``which`` ("x" or "y") axis: every cell labelled on a
        category, a log or an uneven linear axis (thinned by :func:`finish` where labels
        would overlap); an even grid, and a numeric axis of more than :data:`CELL_TICKS`
        cells, keeps matplotlib's ticks (at 1, 2, 5 × 10^k on a log axis)."""
        from matplotlib.ticker import NullLocator

        axis = ax.xaxis if which == "x" else ax.yaxis
        every = self.kind == "category" or len(self.values) <= CELL_TICKS
        if self.kind == "category" or (self.kind == "linear" and not even(self.values)):
            if every:
                axis.set_ticks(self.centres(), [fmt(v, 3) for v in self.values])
        elif self.kind == "log":
            (ax.set_xscale if which == "x" else ax.set_yscale)("log")
            axis.set_minor_locator(NullLocator())
            if every:
                axis.set_ticks(self.centres(), [fmt(v, 3) for v in self.values])


def scale(values: np.ndarray) -> Scale:
    """The scale on which a grid's cells come out most nearly even: linear or log where the
    widest cell is at most :data:`UNEVEN` times the narrowest, else one category per value."""
    v = np.asarray(values)
    if v.dtype.kind == "O":
        return Scale("category", v)
    x = v.astype(float)
    if len(x) < 3:
        return Scale("linear", v)
    lin = _spread(np.diff(x))
    log = _spread(np.diff(np.log(x))) if np.all(x > 0) else np.inf
    if min(lin, log) > UNEVEN:
        return Scale("category", v)
    return Scale("log" if log < lin else "linear", v)


UNEVEN = 3.0
CELL_TICKS = 40  # a numeric axis of more cells is not ticked at every cell


def _spread(d: np.ndarray) -> float:
    """Widest over narrowest step; inf where the steps change sign or vanish."""
    if not (np.all(d > 0) or np.all(d < 0)):
        return np.inf
    d = np.abs(d)
    return float(d.max() / d.min())


def halo(colour: str) -> list:
    """A contrasting outline, so that a line reads on any colour of a map (and in the legend:
    the outline travels with the line's properties)."""
    import matplotlib.patheffects as pe

    back = "white" if colour in ("k", "black", "0.1") else "black"
    return [pe.Stroke(linewidth=OUTLINE, foreground=back), pe.Normal()]


def plain_log_colorbar(cb) -> None:
    """Ticks of a log colour bar at 1, 2, 5 × 10^k (or finer where the range is short), in
    plain numbers (0.2, 1, 5), no minor ticks."""
    lo, hi = float(cb.norm.vmin), float(cb.norm.vmax)
    ticks: list[float] = []
    for subs in ((1, 2, 5), (1, 1.5, 2, 3, 4, 5, 6, 8)):
        k = np.arange(np.floor(np.log10(lo)) - 1, np.ceil(np.log10(hi)) + 1)
        grid = np.sort(np.outer(10.0 ** k, subs).ravel())
        ticks = [float(t) for t in grid if lo * (1 - 1e-9) <= t <= hi * (1 + 1e-9)]
        if len(ticks) >= 3:
            break
    if len(ticks) < 2:
        ticks = [float(t) for t in np.geomspace(lo, hi, 3)]
    cb.ax.minorticks_off()
    cb.set_ticks(ticks, labels=[fmt(t, 3) for t in ticks])
    cb.ax.minorticks_off()


def subtitle(attrs: Mapping[str, Any], axes: Iterable[str], selected: Mapping[str, Any],
             width: int = 100, skip: Iterable[str] = ()) -> list[str]:
    """What a figure holds fixed, as lines of at most ``width`` characters: the horizon, the
    trials per cell, τ and the noise σ (unless they are axes), the other parameters off
    their defaults, and the values ``--select`` fixed."""
    axes, skip = set(axes), set(skip)
    parts = []
    if "duration" in attrs and "duration" not in axes:
        parts.append(f"horizon {fmt(attrs['duration'])} s")
    if "trials_per_cell" in attrs:
        n = int(attrs["trials_per_cell"])
        adaptive = attrs.get("adaptive")
        parts.append(f"up to {n} trials per cell (adaptive)" if adaptive else
                     f"{n} trial{'s' if n != 1 else ''} per cell")
    shown = {"duration", "seed"} | axes | skip | set(selected)
    if "tau" not in shown and "tau" in attrs:
        known = float(attrs.get("tau_known", 0)) != 0
        parts.append(f"tau = {fmt(attrs['tau'])} s ("
                     + ("known, tau_known = 1)" if known else "estimated)"))
        shown |= {"tau", "tau_known"}
    if "noise_std" not in shown and "noise_std" in attrs:
        parts.append(f"noise_std = {fmt(attrs['noise_std'], 3)} {unit('noise_std')}")
        shown.add("noise_std")
    parts += [f"{k} = {fmt(attrs[k])}{_unit_suffix(k)}" for k in P.SPECS
              if k in attrs and k not in shown and differs(k, attrs[k])]
    parts += [f"{k} = {fmt(v)}{_unit_suffix(k)}" for k, v in selected.items()]
    lines: list[str] = []
    for part in parts:  # whole parts to a line, so that no "name = value" is split
        if lines and len(lines[-1]) + 2 + len(part) <= width:
            lines[-1] += ", " + part
        else:
            lines.append(part)
    return [w for line in lines for w in textwrap.wrap(line, width)]


def unit(name: str) -> str:
    key = P.members(name)[0]
    spec = P.SPECS.get(key)
    if spec is None or spec.unit in ("-", ""):
        return ""
    return f"[{spec.unit}]" if "," in spec.unit else spec.unit


def _unit_suffix(name: str) -> str:
    u = unit(name)
    return f" {u}" if u else ""


def chars(fig, fontsize: float) -> int:
    """About how many characters of ``fontsize`` fit across ``fig``."""
    return int(fig.get_figwidth() * 72 / (0.6 * fontsize))


def finish(fig) -> None:
    """One legend for the figure, below its panels (never over data), each label once, in as
    many columns as fit across the figure; then tick labels thinned where they would
    overlap."""
    for leg in list(fig.legends):
        leg.remove()
    handles, seen = [], set()
    for ax in fig.axes:
        if ax.get_legend() is not None:
            ax.get_legend().remove()
        for h, lab in zip(*ax.get_legend_handles_labels()):
            if lab not in seen:
                seen.add(lab)
                handles.append(h)
    ncol = min(len(handles), max(1, int(fig.get_figwidth() / 3.2)))
    while handles:
        leg = fig.legend(handles=handles, loc="outside lower center", ncol=ncol, fontsize=8,
                         frameon=False)
        fig.canvas.draw()
        if ncol == 1 or leg.get_window_extent().width <= fig.bbox.width:
            break
        leg.remove()
        ncol -= 1
    for ax in fig.axes:
        for axis in (ax.xaxis, ax.yaxis):
            plain_log_axis(axis)
    thin_ticks(fig)


def plain_log_axis(axis) -> None:
    """A log axis whose ticks matplotlib places: at 1, 2, 5 × 10^k, in plain numbers."""
    from matplotlib.ticker import FixedLocator, FuncFormatter, LogLocator, NullFormatter

    if axis.get_scale() != "log" or isinstance(axis.get_major_locator(), FixedLocator):
        return
    axis.set_major_locator(LogLocator(subs=(1, 2, 5)))
    axis.set_major_formatter(FuncFormatter(lambda v, _: fmt(v, 3)))
    axis.set_minor_formatter(NullFormatter())


def overlapping(labels, pad: float = 0.0) -> bool:
    """Whether any two of the (drawn) tick labels overlap, ``pad`` pixels kept between."""
    boxes = [t.get_window_extent().padded(pad / 2) for t in labels
             if t.get_visible() and t.get_text()]
    return any(a.overlaps(b) for i, a in enumerate(boxes) for b in boxes[i + 1:])


def thin_ticks(fig, pad: float = 2.0) -> None:
    """Keep every k-th label of an axis with fixed ticks (k = 2, 3, …) until none overlap.
    The search starts at the k below which labels must overlap (the narrowest label over the
    widest tick spacing, both from one drawing): a fine axis is not redrawn once per k."""
    from matplotlib.ticker import FixedLocator

    fig.canvas.draw()
    for ax in fig.axes:
        for axis in (ax.xaxis, ax.yaxis):
            if not isinstance(axis.get_major_locator(), FixedLocator):
                continue
            ticks = list(axis.get_majorticklocs())
            labels = axis.get_ticklabels()
            texts = [t.get_text() for t in labels]
            if len(ticks) < 2 or not overlapping(labels, pad):
                continue
            x = axis is ax.xaxis
            sizes = [b.width if x else b.height for b in
                     (t.get_window_extent() for t in labels if t.get_visible() and t.get_text())]
            px = np.sort(ax.transData.transform(np.column_stack([ticks, ticks]))[:, 0 if x else 1])
            widest = float(np.max(np.diff(px)))
            k = max(2, int((min(sizes) + pad) // widest) if widest > 0 else 2)
            while k < len(ticks):
                axis.set_ticks(ticks, [s if i % k == 0 else "" for i, s in enumerate(texts)])
                fig.canvas.draw()
                if not overlapping(axis.get_ticklabels(), pad):
                    break
                k += 1
            else:
                axis.set_ticks(ticks, [s if i % k == 0 else "" for i, s in enumerate(texts)])
