"""``jaxsim plot``: stability and convergence-time maps of a sweep file, the traced edge of an
edge file, the time series of a run file.

:func:`load` reads what to draw (a metric over the axes left after ``--select``) into a
:class:`MapData`; :func:`figure` draws it and returns the matplotlib Figure (tests inspect it);
:func:`main` writes the PNG. Colour maps are viridis/cividis (colour-blind safe); cells where no
trial converged are hatched and labelled "never", unfinished cells are marked "unfinished";
on a stable-fraction map, cells whose interval contains 0.5 (or, for a ``decide`` study, that
the test left undecided) are hatched "//" as not known to be stable or unstable. Axis scales,
tick labels, the legend and the subtitle follow :mod:`jaxsim.analysis.figstyle`; the theory
(Lemma 2's L·τ = π/2, the forward-Euler boundary) and the path's top speed and yaw rate are
drawn where an axis is a delay, a gain or an actuator limit (:mod:`jaxsim.analysis.overlays`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from ..engine import layout, store, sweep_file
from ..errors import JaxsimError
from ..model import params as P, registry
from ..model.maps import INTERVAL_FIELDS
from ..model.maps import MAP_FIELDS as MAPS
from ..model.maps import quantile
from ..model.outcomes import OUTCOME_FIELDS
from . import figstyle as S
from . import overlays as O
from . import paper

# the maps' own from the metric table (jaxsim.model.registry): label, log scale (and, read
# where it is needed, the per-trial outcome a map is a statistic of: metric_meta)
_MAPS = {k: registry.components("metric").entry(k).meta for k in MAPS}
LOG_METRICS = {k for k, m in _MAPS.items() if m.get("log")} | {"t_conv", "t_tau", "t_div"}
SIGNED_METRICS = {"growth_rate"}  # drawn on a diverging colour map centred on 0
# what a cell whose value is ±inf means, per metric (default: a time that never came)
INF_LABELS = {"growth_rate": ("diverged (+inf)", "decayed below rounding (−inf)")}
LABELS = {**{k: m["label"] for k, m in _MAPS.items() if "label" in m},
          "n_trials": "trials run per cell",
          "growth_rate": "median growth rate of the estimation error [1/s]"}
MAX_PANELS = 12


@dataclass
class MapData:
    study: str
    metric: str
    axes: dict[str, np.ndarray]  # the axes left to draw, in file order
    value: np.ndarray  # (*axes): the metric (median over trials for per-trial variables)
    lo: np.ndarray | None  # 10 % and 90 % over trials (per-trial sources), else None
    hi: np.ndarray | None
    done: np.ndarray  # (*axes) bool
    dt: float | None = None
    uncertain: np.ndarray | None = None  # (*axes) bool: hatched (stable_fraction maps only)
    uncertain_label: str = ""
    ci: tuple[np.ndarray, np.ndarray] | None = None  # the map's interval, where the file has it
    attrs: dict[str, Any] = field(default_factory=dict)  # the parameters, trials per cell
    selected: dict[str, Any] = field(default_factory=dict)  # the values --select fixed


def metric_meta(name: str) -> Mapping[str, Any]:
    """What the metric table says of a map (label, source, log), {} for a name it lacks (a
    map of a file whose metric is not registered here)."""
    metrics = registry.components("metric")
    return metrics.entry(name).meta if name in metrics else {}


def _log(metric: str) -> bool:
    """Drawn on a log scale: a time, or a map of one (the metric table's ``log``)."""
    return metric in LOG_METRICS or bool(metric_meta(metric).get("log"))


def _is_map(metric: str) -> bool:
    return metric in MAPS or metric in registry.components("metric")


def label(name: str) -> str:
    if name in LABELS:
        return LABELS[name]
    if name not in P.SPECS and name in registry.components("metric"):  # from outside
        c = registry.components("metric").entry(name)
        return str(c.meta.get("label") or c.doc or name)
    key = P.members(name)[0]
    spec = P.SPECS.get(key)
    if spec is None:
        return name
    unit = f" [{spec.unit}]" if spec.unit not in ("-", "") else ""
    return f"{name}{unit}"


def load(path: Path, metric: str = "stable_fraction",
         select: Mapping[str, str] | None = None) -> MapData:
    select = dict(select or {})
    with store.open_jaxsim(path, "sweep") as f:
        axes = store.axis_values(f)
        own = sweep_file.map_names(f.attrs)  # the file's maps, not the metric table's
        available = list(own) + [k for k in OUTCOME_FIELDS] + ["n_trials"] + [
            k for k in INTERVAL_FIELDS if k in f]
        if metric not in available:
            raise JaxsimError(f"{path}: no metric {metric!r}; available: {', '.join(available)}")
        attrs = figure_attrs(f.attrs)
        key, selected, left = _select(path, axes, select, attrs, "axis")
        done = f["done"][()][key].astype(bool)
        source = metric if metric in OUTCOME_FIELDS else metric_meta(metric).get("source")
        lo = hi = None
        ci = uncertain = None
        uncertain_label = ""
        if metric == "n_trials":  # a fixed study runs trials_per_cell in every done cell
            value = (f["n_trials"][()][key] if "n_trials" in f else
                     np.where(done, int(f.attrs["trials_per_cell"]), 0)).astype(float)
        elif metric in own or metric in INTERVAL_FIELDS:
            value = f[metric][()][key].astype(float)
            if f"{metric}_lo" in f:
                ci = (f[f"{metric}_lo"][()][key].astype(float),
                      f[f"{metric}_hi"][()][key].astype(float))
            if metric == "stable_fraction" and "decision" in f:
                uncertain = done & (f["decision"][()][key] == 0)
                uncertain_label = "undecided"
            elif metric == "stable_fraction" and ci is not None:
                uncertain = done & (ci[0] <= 0.5) & (ci[1] >= 0.5)
                uncertain_label = f"{100 * float(f.attrs['confidence']):g} % interval holds 0.5"
        else:
            trials = f[metric][()][key].astype(float)
            value = quantile(trials, 0.5)
        if source is not None and source != "stable":
            trials = f[source][()][key].astype(float)
            lo, hi = quantile(trials, 0.1), quantile(trials, 0.9)
        dt = float(f.attrs["dt"]) if "dt" in f.attrs else None
        name = str(f.attrs.get("study_name", Path(path).stem))
    value = np.where(done, value, np.nan)
    return MapData(name, metric, left, value, lo, hi, done, dt, uncertain,
                   uncertain_label, ci, attrs, selected)


# what a run file replayed from a falsify case records of it (jaxsim simulate --case)
CASE_ATTRS = ("case_file", "case", "case_objective", "maximize", "case_noise")


def figure_attrs(attrs: Mapping[str, Any]) -> dict[str, Any]:
    """What a figure reads of a file's attributes: the parameters (text decoded), the trials
    per cell and the adaptive rule."""
    out = {k: attrs[k] for k in (*P.SPECS, "trials_per_cell", "adaptive") if k in attrs}
    return {k: v.decode() if isinstance(v, bytes) else v for k, v in out.items()}


def _select(path, axes: Mapping[str, np.ndarray], select: Mapping[str, str],
            attrs: dict[str, Any], what: str):
    """What ``--select`` (axis name → value as text) picks of a file's ``axes``: the index
    into its datasets, the values picked (also put in ``attrs``, where a figure reads the
    fixed parameters) and the axes left to draw. ``what`` names the axes in a refusal
    (``axis``, ``base axis``)."""
    index: list[Any] = [slice(None)] * len(axes)
    selected = {}
    for name, text in select.items():
        if name not in axes:
            raise JaxsimError(f"{path}: --select {name}: no such {what}; "
                              f"{what.replace('axis', 'axes')}: {', '.join(axes) or '(none)'}")
        i = list(axes).index(name)
        index[i] = _position(path, name, text, axes[name])
        selected[name] = attrs[name] = axes[name][index[i]]
    left = {a: v for a, v in axes.items() if a not in selected}
    return tuple(index), selected, left


def _position(path, name: str, text: str, values: np.ndarray) -> int:
    if values.dtype.kind == "O":
        matches = [i for i, v in enumerate(values) if v == text]
        if matches:
            return matches[0]
        raise JaxsimError(f"{path}: --select {name}={text}: not on the axis; values: "
                          f"{', '.join(map(str, values))}")
    try:
        x = float(text)
    except ValueError:
        raise JaxsimError(f"{path}: --select {name}={text!r} is not a number") from None
    i = int(np.argmin(np.abs(values - x)))
    if not math.isclose(values[i], x, rel_tol=1e-6, abs_tol=1e-12):
        near = sorted(np.argsort(np.abs(values - x))[:3])
        raise JaxsimError(f"{path}: --select {name}={text}: not on the axis; nearest: "
                          f"{', '.join(f'{values[j]:g}' for j in near)}")
    return i


def figure(d: MapData):
    import matplotlib.pyplot as plt

    names = list(d.axes)
    if len(names) == 0:
        raise JaxsimError(f"{d.study}: nothing left to draw: every axis is selected")
    if len(names) > 3:
        raise JaxsimError(f"{d.study}: {len(names)} axes; fix all but three with "
                          f"--select AXIS=VALUE (axes: {', '.join(names)})")
    if len(names) == 1:
        fig, ax = plt.subplots(figsize=(6.4, 4.6), layout="constrained")
        _line(ax, d)
    else:
        panels = [()] if len(names) == 2 else [(i,) for i in range(len(d.axes[names[2]]))]
        if len(panels) > MAX_PANELS:
            raise JaxsimError(f"{d.study}: {len(panels)} panels over {names[2]}; fix it with "
                              f"--select {names[2]}=VALUE")
        cols = min(len(panels), 3)
        rows = -(-len(panels) // cols)
        fig, axs = plt.subplots(rows, cols, figsize=(5.2 * cols + 1.2, 4.2 * rows + 0.6),
                                squeeze=False, layout="constrained")
        for k, sub in enumerate(panels):
            ax = axs.flat[k]
            mesh = _heat(ax, d, sub)
            if sub:
                v = d.axes[names[2]][sub[0]]
                ax.set_title(f"{names[2]} = {S.fmt(v)}{_unit(names[2], v)}", fontsize=10)
        for ax in list(axs.flat)[len(panels):]:
            ax.set_visible(False)
        cb = fig.colorbar(mesh, ax=axs, shrink=0.9)
        cb.set_label(label(d.metric))
        if _log(d.metric):
            S.plain_log_colorbar(cb)
        else:
            finite = d.value[np.isfinite(d.value)]
            if finite.size and finite.min() == finite.max():  # a constant map: one tick
                cb.set_ticks([float(finite.min())], labels=[S.fmt(finite.min(), 4)])
    fig.suptitle(_title(d, fig), fontsize=10)
    S.finish(fig)
    return fig


def _unit(name: str, v) -> str:
    u = S.unit(name)
    return f" {u}" if u and isinstance(v, (float, int, np.floating, np.integer)) else ""


def _title(d: MapData, fig, extra: str = "") -> str:
    head = f"study {d.study!r}: {LABELS.get(d.metric, d.metric)}{extra}"
    return "\n".join([head, *S.subtitle(d.attrs, d.axes, d.selected, S.chars(fig, 10))])


def _fmt(v) -> str:
    return f"{v:g}" if isinstance(v, (float, int, np.floating, np.integer)) else str(v)


def _norm(d: MapData):
    """One colour scale for every panel of the figure (they share one colour bar)."""
    import matplotlib.colors as mcolors

    finite = d.value[np.isfinite(d.value)]
    if d.metric in SIGNED_METRICS:  # a signed rate: a diverging map, white at 0
        top = float(np.abs(finite).max()) if finite.size else 1.0
        top = top if top > 0 else 1.0
        return mcolors.Normalize(vmin=-top, vmax=top), "RdBu_r"
    if _log(d.metric):
        pos = finite[finite > 0]
        vmin, vmax = (float(pos.min()), float(pos.max())) if pos.size else (1e-2, 1.0)
        if vmin == vmax:
            vmin, vmax = vmin / 2, vmax * 2
        return mcolors.LogNorm(vmin=vmin, vmax=vmax), "cividis_r"
    if "fraction" in d.metric:
        return mcolors.Normalize(vmin=0, vmax=1), "viridis"
    vmin, vmax = (float(finite.min()), float(finite.max())) if finite.size else (0.0, 1.0)
    if vmax == vmin:  # a constant map: its one value in the middle of the bar
        return mcolors.Normalize(vmin=vmin - 0.5, vmax=vmin + 0.5), "viridis"
    return mcolors.Normalize(vmin=vmin, vmax=vmax), "viridis"


def map_scales(d: MapData) -> tuple[S.Scale, S.Scale]:
    """The (x, y) scales of a map: its second and first axes."""
    names = list(d.axes)
    return S.scale(d.axes[names[1]]), S.scale(d.axes[names[0]])


# Beyond this many cells along an axis a map is drawn as an image (a cell is then 4 pixels or
# less of a panel at 110 dpi): per-cell patches cost time for every cell and show nothing more.
IMAGE_CELLS = 100


def _heat(ax, d: MapData, sub: tuple):
    import matplotlib.colors as mcolors

    names = list(d.axes)
    y_name, x_name = names[0], names[1]
    z = d.value[(slice(None), slice(None)) + sub]
    done = d.done[(slice(None), slice(None)) + sub]
    sx, sy = map_scales(d)
    xe, ye = sx.edges(), sy.edges()
    log = _log(d.metric)
    norm, cmap = _norm(d)
    # a log scale cannot show a time of 0 (settled from the start): such cells are drawn
    # in their own colour and named in the legend, not as the fastest colour of the scale
    masked = np.ma.masked_invalid(np.where(z > 0, z, np.nan) if log else z)
    image = max(z.shape) > IMAGE_CELLS
    if image:
        mesh = _image(ax, sx, sy, masked, cmap=cmap, norm=norm)
    else:
        mesh = ax.pcolormesh(xe, ye, masked, cmap=cmap, norm=norm, shading="flat")
    unsure = (d.uncertain[(slice(None), slice(None)) + sub] if d.uncertain is not None
              else np.zeros_like(done))
    zero = (z == 0) & done if log else np.zeros(z.shape, bool)
    plus, minus = INF_LABELS.get(d.metric, ("never", "−inf"))
    # (cells, fill, hatch, hatch colour, label): marked over the colours, in this order
    for mask, fill, hatch, edge, text in (
            (zero, "#cc79a7", "++", "0.4", "0 s (from the start; below the log scale)"),
            ((z == np.inf) & done, "0.75", "xx", "0.4", plus),
            ((z == -np.inf) & done, "0.9", "\\\\", "0.4", minus),
            (~done, "white", "..", "0.3", "unfinished"),
            (unsure, None, "//", "0.15", d.uncertain_label)):
        if not mask.any():
            continue
        colours = mcolors.ListedColormap([fill or (0, 0, 0, 0)])
        ones = np.ma.masked_where(~mask, np.ones_like(z))
        if image:  # the fill as an image, the hatch over the merged regions where it shows
            if fill is not None:
                _image(ax, sx, sy, ones, cmap=colours)
            _hatch(ax, sx, sy, mask, hatch, edge)
        else:
            ax.pcolor(xe, ye, ones, hatch=hatch, cmap=colours, edgecolor=edge, lw=0,
                      shading="flat", **({} if fill else {"facecolor": "none", "alpha": None}))
        ax.fill([], [], facecolor=fill or "none", hatch=hatch, edgecolor=edge, label=text)
    sx.apply(ax, "x")
    sy.apply(ax, "y")
    ax.set_xlabel(label(x_name))
    ax.set_ylabel(label(y_name))
    O.on_map(ax, d.attrs, (x_name, sx), (y_name, sy))
    ax.set_xlim(xe[0], xe[-1])
    ax.set_ylim(ye[0], ye[-1])
    return mesh


def _drawn(s: S.Scale) -> tuple[np.ndarray, object]:
    """A map axis's cell edges in the coordinate its cells are drawn evenly in (log10 of the
    value on a log axis, else the axis's own), and the transform from it to the axis's data."""
    from matplotlib.scale import InvertedLogTransform
    from matplotlib.transforms import IdentityTransform

    if s.kind == "log":
        return np.log10(s.edges()), InvertedLogTransform(10)
    return s.edges(), IdentityTransform()


def _image(ax, sx: S.Scale, sy: S.Scale, values, **kw):
    """``values`` (y, x) as one image over the cells of the two scales: each cell's colour,
    without a patch per cell. The image's pixels are even in the drawn coordinates
    (:func:`_drawn`); an uneven axis is sampled at half its narrowest cell (at most 4096
    pixels), each pixel taking the cell it lies in."""
    from matplotlib.transforms import blended_transform_factory

    (ux, tx), (uy, ty) = _drawn(sx), _drawn(sy)
    iy, ix = _pixels(uy), _pixels(ux)
    img = values[iy][:, ix]
    return ax.imshow(img, origin="lower", extent=(ux[0], ux[-1], uy[0], uy[-1]),
                     aspect="auto", interpolation="nearest", resample=False,
                     transform=blended_transform_factory(tx, ty) + ax.transData, **kw)


def _pixels(edges: np.ndarray) -> np.ndarray:
    """The cell of each pixel of an image over ``edges``: one pixel per cell where they are
    even, else pixels at half the narrowest cell."""
    w = np.diff(edges)
    if np.allclose(w, w[0], rtol=1e-6):
        return np.arange(len(w))
    n = int(min(4096, max(len(w), np.ceil(2 * (edges[-1] - edges[0]) / w.min()))))
    centres = edges[0] + (np.arange(n) + 0.5) * (edges[-1] - edges[0]) / n
    return np.clip(np.searchsorted(edges, centres, side="right") - 1, 0, len(w) - 1)


def _hatch(ax, sx: S.Scale, sy: S.Scale, mask: np.ndarray, hatch: str, colour: str) -> None:
    """``hatch`` over the regions of ``mask`` as a few merged outlines (the 0.5 contour of the
    mask, which runs along the cells' edges), not one hatched patch per cell: a region of
    many cells shows its hatch, a cell smaller than the hatch's spacing could not."""
    from matplotlib.transforms import blended_transform_factory

    (ux, tx), (uy, ty) = _drawn(sx), _drawn(sy)
    # centres, and the outer edges as one more row and column of the border's own values,
    # so that a region reaches the map's border
    cx = np.concatenate([ux[:1], (ux[1:] + ux[:-1]) / 2, ux[-1:]])
    cy = np.concatenate([uy[:1], (uy[1:] + uy[:-1]) / 2, uy[-1:]])
    m = np.pad(mask.astype(float), 1, mode="edge")
    cs = ax.contourf(cx, cy, m, levels=[0.5, 1.5], colors="none", hatches=[hatch],
                     transform=blended_transform_factory(tx, ty) + ax.transData)
    cs.set_edgecolor(colour)
    cs.set_linewidth(0)


def _line(ax, d: MapData) -> None:
    """A 1-D cut: the metric against the one axis left, y from 0 on a linear scale, the
    boundary or the path's limit on that axis marked (:func:`~jaxsim.analysis.overlays.marks`)."""
    (name,) = d.axes
    v = d.axes[name]
    x = np.arange(len(v)) if v.dtype.kind == "O" else v.astype(float)
    y = d.value
    finite = np.isfinite(y)
    ax.plot(x[finite], y[finite], "o-", color="#0072B2", label="median over trials"
            if not _is_map(d.metric) or d.lo is not None else d.metric)
    if d.ci is not None:  # the map's confidence interval, where both ends are finite
        ok = finite & np.isfinite(d.ci[0]) & np.isfinite(d.ci[1])
        ax.errorbar(x[ok], y[ok], yerr=[y[ok] - d.ci[0][ok], d.ci[1][ok] - y[ok]], fmt="none",
                    ecolor="#0072B2", capsize=3, lw=1, label="confidence interval")
    if d.uncertain is not None and d.uncertain.any():
        ax.plot(x[d.uncertain], y[d.uncertain], "o", mfc="white", mec="#D55E00", ms=8,
                label=d.uncertain_label)
    if d.lo is not None:  # the band is drawn where both ends are finite
        ok = np.isfinite(d.lo) & np.isfinite(d.hi)
        ax.fill_between(x, np.where(ok, d.lo, np.nan), np.where(ok, d.hi, np.nan),
                        color="#56B4E9", alpha=0.35, label="10–90 % of trials")
    never = np.isinf(y) & d.done
    if never.any():
        top = np.nanmax(y[finite]) if finite.any() else 1.0
        ax.plot(x[never], np.full(never.sum(), top), "x", color="#D55E00", ms=9,
                label="never (no convergence)")
    if (~d.done).any():
        for xi in x[~d.done]:
            ax.axvspan(xi - 0.5 * _step(x), xi + 0.5 * _step(x), color="0.9", hatch="..",
                       label="unfinished" if xi == x[~d.done][0] else None)
    if v.dtype.kind == "O":
        ax.set_xticks(x, [str(s) for s in v])
    else:
        if S.log_line_axis(v):
            ax.set_xscale("log")
        O.on_cut(ax, d.attrs, name, x)
    if "fraction" in d.metric:
        ax.set_ylim(0, 1.05)
    else:
        ax.set_ylim(bottom=0)
    ax.set_xlabel(label(name))
    ax.set_ylabel(label(d.metric))


def _step(x) -> float:
    return float(np.min(np.diff(x))) if len(x) > 1 else 1.0


def default_output(path: Path, metric: str) -> Path:
    path = Path(path)
    suffix = "" if metric == "stable_fraction" else f"_{metric}"
    return path.with_name(f"{path.stem}{suffix}.png")


def build(path: Path, metric: str = "stable_fraction",
          select: Mapping[str, str] | None = None, over: Path | None = None):
    """The Figure of ``path``: a sweep file's map, an edge file's edge (the latter over the
    sweep map ``over`` if given), or a run file's time series (dispatched on its
    ``jaxsim_kind``)."""
    select = dict(select or {})
    kind = file_kind(path)
    if kind == "edge":
        return _edge_main(path, metric, select, over)
    if kind == "falsify":
        raise JaxsimError(f"{path}: a jaxsim falsify file (a search's worst cases), which plot "
                          f"does not draw; plot draws sweep, edge and run files: replay a case "
                          f"with jaxsim simulate --case {path}[:K], then plot its run file")
    if kind == "run":
        given = [f for f, on in (("--metric", metric != "stable_fraction"),
                                 ("--select", bool(select)), ("--over", over is not None)) if on]
        if given:
            raise JaxsimError(f"{path}: a run file is drawn as its time series; {given[0]} "
                              f"applies to sweep and edge files")
        return paper.run_figure(*load_run(path))
    if over is not None:
        raise JaxsimError(f"{path}: --over draws an edge over a map; give the edge file "
                          f"first: jaxsim plot EDGE.h5 --over MAP.h5")
    return figure(load(path, metric, select))


def load_run(path: Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """The time series of a run file (``jaxsim simulate``, ``reproduce``) and its parameters."""
    with store.open_jaxsim(path, "run") as f:
        series = {k: f[k][()] for k in f}
        params = figure_attrs(f.attrs)
        params.update({k: v.decode() if isinstance(v, bytes) else v
                       for k, v in f.attrs.items() if k in CASE_ATTRS})
    return series, params


def main(path: Path, output: Path | None, metric: str, select: Mapping[str, str],
         over: Path | None = None) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = build(path, metric, select, over)
    out = Path(output) if output else default_output(path, metric)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(out, dpi=110)
    except OSError as e:
        raise JaxsimError(f"{out}: cannot write the figure ({e.strerror or e})") from None
    finally:
        plt.close(fig)
    return out


def _edge_main(path: Path, metric: str, select: Mapping[str, str], over: Path | None):
    """The edge figure of ``path``; ``--select`` fixes base axes of the edge and axes of the
    ``--over`` map alike (each takes the names it has); ``--metric`` is the map's."""
    select = dict(select)
    if over is None:
        if metric != "stable_fraction":
            raise JaxsimError(f"{path}: --metric {metric} draws a sweep map; an edge file has "
                              f"none (add --over MAP.h5 to draw the edge over one)")
        return edge_figure(load_edge(path, select))
    with store.open_jaxsim(path, "edge") as f:
        edge_axes = set(layout.axis_names(f))
    with store.open_jaxsim(over, "sweep") as f:
        map_axes = set(layout.axis_names(f))
    unknown = [k for k in select if k not in edge_axes | map_axes]
    if unknown:
        raise JaxsimError(f"--select {unknown[0]}: no such axis in {path} "
                          f"({', '.join(sorted(edge_axes)) or 'none'}) or {over} "
                          f"({', '.join(sorted(map_axes)) or 'none'})")
    e = load_edge(path, {k: v for k, v in select.items() if k in edge_axes})
    with store.reading(over):  # what HDF5 raises on its data names the map, not the edge
        m = load(over, metric, {k: v for k, v in select.items() if k in map_axes})
    return edge_figure(e, m)


# --- edge files (`jaxsim edge`) ------------------------------------------------------------

@dataclass
class EdgeData:
    """What an edge figure draws: the traced edge of ``along`` over the base axes left after
    ``--select``, with its final bracket."""

    study: str
    along: str
    criterion: str
    level: float
    log: bool  # the k-section ran in log(along)
    axes: dict[str, np.ndarray]  # the base axes left to draw, in file order
    edge: np.ndarray  # (*axes): the bracket's midpoint; NaN where not found
    lo: np.ndarray  # (*axes): the final bracket
    hi: np.ndarray
    found: np.ndarray  # (*axes) bool: the criterion changes inside [lo, hi]
    finished: np.ndarray  # (*axes) bool: the cell's search is over (found or not)
    monotone: np.ndarray  # (*axes) bool: no round saw the criterion flip more than once
    span: tuple[float, float]  # the range searched, [lo, hi] of the [edge] table
    dt: float | None = None
    attrs: dict[str, Any] = field(default_factory=dict)  # the parameters, trials per cell
    selected: dict[str, Any] = field(default_factory=dict)  # the values --select fixed


def file_kind(path: Path) -> str | None:
    """The ``jaxsim_kind`` of a file (None where it has none or is not HDF5): what to draw."""
    import h5py

    path = Path(path)
    if not path.exists() or not h5py.is_hdf5(path):
        return None
    try:
        with h5py.File(path, "r") as f:
            k = f.attrs.get("jaxsim_kind")
    except OSError:
        return None
    return k.decode() if isinstance(k, bytes) else k


def load_edge(path: Path, select: Mapping[str, str] | None = None) -> EdgeData:
    from ..engine import edge as E

    select = dict(select or {})
    with store.open_jaxsim(path, "edge") as f:
        a = f.attrs
        axes = store.axis_values(f)
        along = str(a["edge_along"])
        spec = E.EdgeSpec(along=along, lo=float(a["edge_lo"]), hi=float(a["edge_hi"]),
                          log=bool(a["edge_log"]), rtol=float(a["edge_rtol"]),
                          criterion=str(a["edge_criterion"]), level=float(a["edge_level"]),
                          probes=int(a["edge_probes"]))
        attrs = figure_attrs(a)
        key, selected, left = _select(path, axes, select, attrs, "base axis")
        edge, lo, hi = (f[k][()][key].astype(float) for k in ("edge", "edge_lo", "edge_hi"))
        found = f["found"][()][key].astype(bool)
        monotone = f["monotone"][()][key].astype(bool)
        rounds = f["rounds"][()][key]
        dt = float(a["dt"]) if "dt" in a else None
        name = str(a.get("study_name", Path(path).stem))
    with np.errstate(invalid="ignore"):
        narrow = E.final(lo, hi, spec)
    # a cell is finished when round 0 found no change (it ran, nothing to bracket) or its
    # bracket is final; the rest were still open when the trace stopped
    finished = np.where(found, narrow, rounds > 0)
    return EdgeData(name, along, spec.criterion, spec.level, spec.log, left, edge, lo, hi,
                    found, np.asarray(finished, bool), monotone, (spec.lo, spec.hi), dt,
                    attrs, selected)


def edge_figure(e: EdgeData, over: MapData | None = None):
    """The edge against its base axis with its bracket as error bars (one base axis), or as
    a contour (two); the theory curves when ``along`` and the base are a gain and a delay;
    with ``over``, drawn over that sweep map (its axes: the base axes and ``along`` for one
    base axis, the base axes for two)."""
    import matplotlib.pyplot as plt

    names = list(e.axes)
    if not names:
        raise JaxsimError(f"{e.study}: no base axis left to draw against (edge of {e.along}: "
                          f"{_fmt(float(e.edge))}); see `jaxsim info`")
    if len(names) > 2:
        raise JaxsimError(f"{e.study}: {len(names)} base axes; fix all but two with "
                          f"--select AXIS=VALUE (base axes: {', '.join(names)})")
    choice = [n for n in names if e.axes[n].dtype.kind == "O"]
    if choice and (len(names) == 2 or over is not None):
        raise JaxsimError(f"{e.study}: base axis {choice[0]} is not numeric; fix it with "
                          f"--select")
    if over is not None:
        want = set(names) | ({e.along} if len(names) == 1 else set())
        if set(over.axes) != want:
            raise JaxsimError(f"--over {over.study}: the map's axes are "
                              f"{', '.join(over.axes) or '(none)'}; the edge needs "
                              f"{', '.join(sorted(want))} (fix the others with --select)")
        fig = figure(over)
        ax = fig.axes[0]
        y_name, x_name = list(over.axes)[:2]
        scales = map_scales(over)
        if len(names) == 1:
            before = (len(ax.lines), len(ax.collections))
            _edge_line(ax, e, flip=(x_name == e.along), over=True, scales=scales)
            _extend_to(ax, ax.lines[before[0]:], ax.collections[before[1]:])
        else:
            _edge_contour(ax, e, x_name, y_name, lines_only=True, scales=scales)
        fig.suptitle(_title(over, fig, f"; edge of {e.along} from {e.study!r}"), fontsize=10)
        S.finish(fig)
        return fig
    fig, ax = plt.subplots(figsize=(6.4, 4.8), layout="constrained")
    if len(names) == 1:
        _edge_line(ax, e, flip=False, over=False)
    else:
        y_name, x_name = names
        mesh = _edge_contour(ax, e, x_name, y_name, lines_only=False)
        if mesh is not None:
            cb = fig.colorbar(mesh, ax=ax, shrink=0.9, format="%.3g")
            cb.set_label(f"edge of {label(e.along)}")
            if e.log:
                S.plain_log_colorbar(cb)
        O.on_map(ax, e.attrs, (x_name, _line_scale(e.axes[x_name])),
                 (y_name, _line_scale(e.axes[y_name])))
    head = f"study {e.study!r}: edge of {e.along} ({e.criterion!r}, level {e.level:g})"
    skip = {e.along} | ({"tau_known"} if e.along == "tau" else set())
    fig.suptitle("\n".join([head, *S.subtitle(e.attrs, e.axes, e.selected, S.chars(fig, 9), skip)]),
                 fontsize=9)
    S.finish(fig)
    return fig


def _extend_to(ax, lines, collections) -> None:
    """Widen ``ax``'s limits (never narrow them) to every finite point of ``lines`` and of the
    line ``collections`` (error bars), so that an edge drawn over a map is not clipped where
    it leaves the map's range; the map ends there, the edge goes on over white."""
    from matplotlib.collections import LineCollection

    pts = [np.column_stack([np.asarray(ln.get_xdata(), float),
                            np.asarray(ln.get_ydata(), float)]) for ln in lines]
    pts += [np.asarray(seg, float) for c in collections if isinstance(c, LineCollection)
            for seg in c.get_segments() if len(seg)]
    pts = [p for p in pts if p.size]
    if not pts:
        return
    xy = np.concatenate(pts)
    for i, (get, put, scale) in enumerate(((ax.get_xlim, ax.set_xlim, ax.get_xscale()),
                                           (ax.get_ylim, ax.set_ylim, ax.get_yscale()))):
        v = xy[:, i][np.isfinite(xy[:, i]) & ((xy[:, i] > 0) if scale == "log" else True)]
        if not v.size:
            continue
        lo, hi = get()
        flip = lo > hi
        a, b = sorted((lo, hi))
        if v.min() >= a and v.max() <= b:
            continue
        if scale == "log":
            a, b = min(a, v.min() / 1.05), max(b, v.max() * 1.05)
        else:
            pad = 0.03 * (max(b, v.max()) - min(a, v.min()))
            a, b = (min(a, v.min() - pad) if v.min() < a else a,
                    max(b, v.max() + pad) if v.max() > b else b)
        put((b, a) if flip else (a, b))


def _line_scale(values: np.ndarray) -> S.Scale:
    """A continuous axis (an edge's contour, a line): log or linear, never categories."""
    return S.Scale("log" if S.log_line_axis(values) else "linear", np.asarray(values))


def _edge_line(ax, e: EdgeData, flip: bool, over: bool, scales=None) -> None:
    """The edge over one base axis, its bracket as error bars; ``flip`` puts ``along`` on
    the x axis. ``over``: drawn over a map (through its ``scales``, x and y), whose scales,
    labels and theory curves stay. Alone, y runs from 0 on a linear scale unless both the
    base axis and the search are logarithmic (a power law), and the boundary on the base
    axis is marked (:func:`~jaxsim.analysis.overlays.marks`)."""
    (name,) = e.axes
    v = e.axes[name]
    x = np.arange(len(v)) if v.dtype.kind == "O" else v.astype(float)
    ok = e.found & np.isfinite(e.edge)
    sx, sy = scales if scales is not None else (None, None)

    def at(px, py):  # data coordinates: through the map's scales, if over one
        if sx is None:
            return px, py
        return sx.pos(px), sy.pos(py)

    colour = "#D55E00" if over else "#0072B2"  # orange over a viridis map
    plot = {"fmt": "o-", "color": colour, "ms": 4, "lw": 1.4, "capsize": 3,
            "label": f"edge of {e.along} (bracket: error bars)"}
    if flip:
        cx, lo_, hi_ = at(e.edge[ok], x[ok])[0], at(e.lo[ok], x[ok])[0], at(e.hi[ok], x[ok])[0]
        ax.errorbar(cx, at(e.edge[ok], x[ok])[1], xerr=[cx - lo_, hi_ - cx], **plot)
    else:
        cy, lo_, hi_ = at(x[ok], e.edge[ok])[1], at(x[ok], e.lo[ok])[1], at(x[ok], e.hi[ok])[1]
        ax.errorbar(at(x[ok], e.edge[ok])[0], cy, yerr=[cy - lo_, hi_ - cy], **plot)
    flips = ok & ~e.monotone
    if flips.any():
        px, py = (e.edge[flips], x[flips]) if flip else (x[flips], e.edge[flips])
        ax.plot(*at(px, py), "s", mfc="none", mec="0.2", ms=9,
                label="not monotone: a round saw the criterion flip more than once")
    open_ = ok & ~e.finished
    if open_.any():
        px, py = (e.edge[open_], x[open_]) if flip else (x[open_], e.edge[open_])
        ax.plot(*at(px, py), "o", mfc="white", mec=colour, ms=8,
                label="unfinished (bracket open)")
    none = ~e.found & e.finished
    if none.any():
        # no change of the criterion in [lo, hi]: marked at the top of the range searched
        top = np.full(none.sum(), e.span[1])
        px, py = (top, x[none]) if flip else (x[none], top)
        ax.plot(*at(px, py), "x", color="0.35", ms=8,
                label=f"no edge in [{_fmt(e.span[0])}, {_fmt(e.span[1])}]")
    if over:
        return
    pair = O.pair(name, e.along) if v.dtype.kind != "O" else None
    if pair is not None:
        O.on_edge(ax, name, x, e.dt)
    log_x = v.dtype.kind != "O" and S.log_line_axis(v)
    if v.dtype.kind == "O":
        ax.set_xticks(x, [str(s) for s in v])
    elif log_x:
        ax.set_xscale("log")
    if e.log and log_x:
        ax.set_yscale("log")
    else:
        ax.set_ylim(bottom=0)
    if pair is None and v.dtype.kind != "O":
        O.on_cut(ax, e.attrs, name, x)
    ax.set_xlabel(label(name))
    ax.set_ylabel(f"edge of {label(e.along)}")


def _edge_contour(ax, e: EdgeData, x_name: str, y_name: str, lines_only: bool, scales=None):
    """The edge over two base axes: filled contours (or, over a map, labelled lines drawn
    through its ``scales``); cells without an edge in [lo, hi] hatched."""
    import matplotlib.colors as mcolors

    names = list(e.axes)
    z = e.edge if names == [y_name, x_name] else e.edge.T
    found = e.found if names == [y_name, x_name] else e.found.T
    xs, ys = e.axes[x_name].astype(float), e.axes[y_name].astype(float)
    sx, sy = scales if scales is not None else (_line_scale(xs), _line_scale(ys))
    px, py = sx.pos(xs), sy.pos(ys)
    finite = z[np.isfinite(z)]
    mesh = None
    if finite.size and (z.shape[0] < 2 or z.shape[1] < 2):
        raise JaxsimError(f"{e.study}: a contour needs at least two values on each base axis "
                          f"({x_name}: {len(xs)}, {y_name}: {len(ys)}); fix one with --select")
    if finite.size:
        lo_, hi_ = float(finite.min()), float(finite.max())
        if hi_ <= lo_:
            hi_ = lo_ * 1.01 + 1e-12
        if e.log and lo_ > 0:
            levels = np.geomspace(lo_, hi_, 9)
            norm = mcolors.LogNorm(vmin=lo_, vmax=hi_)
        else:
            levels = np.linspace(lo_, hi_, 9)
            norm = mcolors.Normalize(vmin=lo_, vmax=hi_)
        zm = np.ma.masked_invalid(z)
        if lines_only:
            cs = ax.contour(px, py, zm, levels=levels, colors="#D55E00", linewidths=1.2)
            ax.clabel(cs, fontsize=7, fmt="%.3g")
            ax.plot([], [], "-", color="#D55E00", label=f"edge of {e.along} (contours)")
        else:
            mesh = ax.contourf(px, py, zm, levels=levels, cmap="viridis", norm=norm)
            ax.contour(px, py, zm, levels=levels, colors="k", linewidths=0.5)
    none = ~found & np.isnan(z)
    if none.any():
        xe, ye = sx.edges(), sy.edges()
        ax.pcolor(xe, ye, np.ma.masked_where(~none, np.ones_like(z)), hatch="xx",
                  cmap=mcolors.ListedColormap(["0.85"]), edgecolor="0.4", lw=0, shading="flat")
        ax.fill([], [], facecolor="0.85", hatch="xx", edgecolor="0.4",  # its legend entry
                label=f"no edge in [{_fmt(e.span[0])}, {_fmt(e.span[1])}]")
    if not lines_only:
        for s_, setter in ((sx, ax.set_xscale), (sy, ax.set_yscale)):
            if s_.kind == "log":
                setter("log")
        ax.set_xlabel(label(x_name))
        ax.set_ylabel(label(y_name))
    return mesh
