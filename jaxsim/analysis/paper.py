"""The paper's scenario (Section 4) as ``jaxsim reproduce`` shows it: the figures that answer
the paper's Figs. 3–10 from a recorded run, and the measured outcomes beside the published
ones."""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from ..model.metrics import wrap_angle
from . import theory
from .summary import fmt

PUBLISHED = {
    "t_tau": "about 0.25 s (Figs. 9–10)",
    "rms_error": "tends to zero despite the noise (Fig. 4)",
    "stable": "yes: the robot tracks the path (Fig. 3)",
}


def report(outcome: Mapping[str, Any], resolved: Mapping[str, Any]) -> str:
    rows = [("τ̂ settles within ±%g ms of τ after" % (resolved["band_tau"] * 1e3),
             f"{fmt(outcome['t_tau'])} s", PUBLISHED["t_tau"]),
            (f"RMS position error, last {resolved['rms_window']:g} s",
             f"{outcome['rms_error'] * 1e3:.2f} mm", PUBLISHED["rms_error"]),
            ("tracking error enters its band for good after",
             f"{fmt(outcome['t_conv'])} s", "—"),
            ("final τ̂ (τ = %g s)" % resolved["tau"], f"{outcome['final_tau_hat']:.4f} s", "τ"),
            ("stable", fmt(outcome["stable"]), PUBLISHED["stable"])]
    rho = theory.path_rho(resolved["trajectory"], resolved, threshold=resolved["dw_hold"])
    bound = float(theory.lemma1_bound(rho.rho1, rho.rho2))
    rows.append(("Lemma 1 on this path: ρ1, ρ2 of |w_r'| [rad/s²]",
                 f"{rho.rho1:.3g}, {rho.rho2:.3g}", "not published"))
    rows.append(("  its sufficient gain 2ρ2/ρ1² [s²/rad] vs G used", f"{bound:.3g}",
                 f"G = {resolved['G']:g} (docs: choosing G)"))
    w = max(columns(r[0]) for r in rows)
    lines = [f"Paper scenario (Guechi et al. 2012, Section 4), G = {resolved['G']:g}, "
             f"noise σ = {resolved['noise_std']:.4g}, {resolved['trajectory']} path",
             f"{'':<{w}}  {'measured':>10}   paper"]
    lines += [f"{a}{' ' * (w - columns(a))}  {b:>10}   {c}" for a, b, c in rows]
    return "\n".join(lines)


def columns(text: str) -> int:
    """The columns ``text`` takes on a terminal: a combining character (the hat of τ̂) takes
    none, so ``len`` would pad its row one column short."""
    import unicodedata

    return sum(not unicodedata.combining(ch) for ch in text)


def _errors(s):
    return (s["x"] - s["x_ref"], s["y"] - s["y_ref"],
            np.asarray(wrap_angle(s["theta"] - s["theta_ref"])))


def _canvas(fig, size: tuple[float, float]):
    """``fig`` (a Figure or a SubFigure of :func:`run_figure`), or a new Figure of ``size``."""
    import matplotlib.pyplot as plt

    return plt.figure(figsize=size, layout="constrained") if fig is None else fig


def fig_paths(s, p, fig=None):
    fig = _canvas(fig, (6, 5))
    ax = fig.subplots()
    ax.plot(s["x_ref"], s["y_ref"], "k--", lw=1.2, label="reference $(x_r, y_r)$")
    ax.plot(s["x"], s["y"], color="#0072B2", lw=1.2, label="robot $(x, y)$")
    ax.plot(s["x_hat"], s["y_hat"], color="#E69F00", lw=0.8, alpha=0.8,
            label=r"estimate $(\hat x, \hat y)$")
    ax.plot(s["x"][0], s["y"][0], "o", color="#0072B2", label="start")
    ax.set(xlabel="x [m]", ylabel="y [m]", aspect="equal",
           title="Paths (paper Fig. 3): reference, robot, estimate")
    ax.legend(loc="best", fontsize=8)
    return fig


def fig_tracking(s, p, fig=None):
    ex, ey, eth = _errors(s)
    fig = _canvas(fig, (7, 6))
    axs = fig.subplots(3, 1, sharex=True)
    for ax, e, lab in zip(axs, (ex, ey, eth), ("$x - x_r$ [m]", "$y - y_r$ [m]",
                                                r"$\theta - \theta_r$ [rad]")):
        ax.plot(s["t"], e, color="#0072B2", lw=0.8)
        ax.axhline(0, color="k", lw=0.5)
        ax.set_ylabel(lab)
    axs[0].set_title("Tracking errors (paper Fig. 4)")
    axs[-1].set_xlabel("t [s]")
    return fig


def fig_velocities(s, p, fig=None):
    """v, w against their references and the errors, on the full range of the data: the
    transient of the first second (|w| up to peak_w) is not clipped."""
    fig = _canvas(fig, (9, 5.5))
    axs = fig.subplots(2, 2, sharex=True)
    for col, (a, ar, unit) in enumerate((("v", "v_ref", "m/s"), ("w", "w_ref", "rad/s"))):
        axs[0, col].plot(s["t"], s[a], color="#0072B2", lw=0.8, label=a)
        axs[0, col].plot(s["t"], s[ar], "k--", lw=1, label=f"{a}_r")
        axs[0, col].set_ylabel(f"{a} [{unit}]")
        axs[0, col].legend(fontsize=8)
        axs[1, col].plot(s["t"], s[a] - s[ar], color="#D55E00", lw=0.8)
        axs[1, col].set_ylabel(f"{a} − {a}_r [{unit}]")
        axs[1, col].set_xlabel("t [s]")
    fig.suptitle("Linear and angular velocities and their errors (paper Figs. 6–8)")
    return fig


def fig_tau(s, p, fig=None):
    fig = _canvas(fig, (9, 3.5))
    axs = fig.subplots(1, 2)
    for ax, t_end in zip(axs, (s["t"][-1], 1.0)):
        m = s["t"] <= t_end
        ax.plot(s["t"][m], s["tau_hat"][m], color="#0072B2", lw=1, label=r"$\hat\tau$")
        ax.axhline(p["tau"], color="k", ls="--", lw=1, label=r"$\tau$")
        ax.axhspan(p["tau"] - p["band_tau"], p["tau"] + p["band_tau"], color="0.85",
                   label=f"±{p['band_tau'] * 1e3:g} ms band")
        ax.set(xlabel="t [s]", ylabel="delay [s]", ylim=(0, p["tau_max"] * 1.05))
    axs[0].set_title(r"Delay estimate $\hat\tau$ (paper Fig. 9)")
    axs[1].set_title("First second (paper Fig. 10)")
    axs[0].legend(fontsize=8, loc="lower right")
    return fig


FIGURES = {"paths": fig_paths, "tracking_errors": fig_tracking, "velocities": fig_velocities,
           "tau_hat": fig_tau}


def run_title(p) -> str:
    """What ran, in the run figure's title: the path, the horizon, τ and τ̂(0), the noise (a
    replayed falsify case's adversarial noise as such), the gains, the estimator form and the
    integrator."""
    if "case_file" in p:
        noise = (f"case {p.get('case')} of {p['case_file']}, "
                 + ("adversarial noise" if p.get("case_noise") == "adversarial"
                    else f"noise_std = {p['noise_std']:.3g} [m, rad]"))
    else:
        noise = f"noise_std = {p['noise_std']:.3g} [m, rad]"
    return (f"run: {p.get('trajectory', 'bezier')} path, horizon {p['duration']:g} s, "
            f"tau = {p['tau']:g} s, tau_hat0 = {p['tau_hat0']:g} s, {noise}, "
            f"G = {p['G']:g}, L = {p['L1']:g}, {p['L2']:g}, {p['L3']:g} 1/s\n"
            f"w_source = {p.get('w_source', 'oracle')}, "
            f"integrator = {p.get('integrator', 'euler')}, dt = {p['dt']:g} s, "
            f"{p.get('dtype', 'float32')}")


def run_figure(s, p):
    """A recorded run (``jaxsim simulate``, ``reproduce``) on one page, as ``jaxsim plot`` draws
    it: the four figures of :data:`FIGURES`, each a panel of its own."""
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(16, 11.5), layout="constrained")
    (a, b), (c, d) = fig.subfigures(2, 2, width_ratios=(6.5, 9), height_ratios=(6, 5))
    fig_paths(s, p, a)
    fig_velocities(s, p, b)
    fig_tracking(s, p, c)
    fig_tau(s, p, d)
    fig.suptitle(run_title(p), fontsize=11)
    return fig
