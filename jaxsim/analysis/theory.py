"""Analytic results the simulator is checked against: pure numpy.

Two stability questions of the paper reduce to closed forms.

*The observer (Lemma 2).* With τ̂ = τ and no noise the heading error of the predictor
observer (16) obeys the scalar delay equation

    e'(t) = −L e(t − τ),

and so do the x and y errors where θ̃ = 0 (otherwise they are driven by v(cos θ − cos θ̂));

asymptotically stable iff 0 < Lτ < π/2. Its characteristic equation s = −L e^{−sτ} has the
rightmost root s* = W0(−Lτ)/τ, W0 the principal branch of the Lambert W function (Hayes 1950;
Asl & Ulsoy 2003; that W0 gives the *rightmost* root: Shinozaki & Mori 2006). The simulator
integrates with forward Euler at step dt, and for a delay of N = τ/dt whole steps the error
obeys the difference equation

    e_{k+1} = e_k − L·dt·e_{k−N},        characteristic polynomial z^{N+1} − z^N + L·dt,

stable iff 0 < L·dt < 2 sin(π/(4N + 2)) (Levin & May 1976), i.e.
(Lτ)_crit = 2N sin(π/(4N + 2)) → π/2 as N → ∞ (1.4946 at N = 10, 1.5630 at N = 100).

*The delay estimator (Lemma 1).* The sliding-mode estimator (8), (10) converges in finite time
when ρ1 ≤ |w'| ≤ ρ2 and G > 2ρ2/ρ1² (:func:`lemma1_bound`, :func:`path_rho`); see
:func:`lemma1_bound` for the two limits that the Euler-discretised closed loop adds.

Fractional delays. The simulator reads its delay lines by linear interpolation between whole
steps (:func:`jaxsim.model.delay_line.read`). With N = n + f (n whole, 0 ≤ f < 1) and τ̂ = τ, both
z(t − τ) and x̂(t − τ̂) are read with the same weights, so the error obeys exactly

    e_{k+1} = e_k − a·[(1 − f)·e_{k−n} + f·e_{k−n−1}],      a = L·dt,

with characteristic polynomial z^{n+2} − z^{n+1} + a(1 − f)z + a f (for f = 0 it is
z·(z^{n+1} − z^n + a): the extra root z = 0 is harmless). :func:`discrete_roots`,
:func:`discrete_rate`, :func:`euler_boundary_LT` and :func:`euler_boundary_L` all use this
polynomial, so they are exact for the simulated scheme at any N ≥ 0; for whole N the boundary
is Levin & May's closed form.

References
----------
.. [1] E.-H. Guechi, J. Lauber, M. Dambrine, M. Defoort, "Output feedback controller design of
   a unicycle-type mobile robot with delayed measurements", IET Control Theory & Applications
   6(5):726–733, 2012, doi:10.1049/iet-cta.2010.0591.
.. [2] N. D. Hayes, "Roots of the transcendental equation associated with a certain
   difference-differential equation", J. London Math. Soc. 25:226–232, 1950.
.. [3] F. M. Asl, A. G. Ulsoy, "Analysis of a system of linear delay differential equations",
   J. Dynamic Systems, Measurement and Control 125(2):215–223, 2003.
.. [4] H. Shinozaki, T. Mori, "Robust stability analysis of linear time-delay systems by
   Lambert W function: some extreme point results", Automatica 42(10):1791–1799, 2006.
.. [5] S. A. Levin, R. M. May, "A note on difference-delay equations", Theoretical Population
   Biology 9(2):178–187, 1976.
.. [6] R. M. Corless, G. H. Gonnet, D. E. G. Hare, D. J. Jeffrey, D. E. Knuth, "On the Lambert
   W function", Advances in Computational Mathematics 5:329–359, 1996.
"""

from __future__ import annotations

import math
from typing import Any, Mapping, NamedTuple

import numpy as np

from ..engine.devices import x64
from ..model import params, paths

__all__ = [
    "lambert_w0", "rightmost_root", "decay_rate", "continuous_boundary", "discrete_roots",
    "discrete_rate", "euler_boundary_LT", "euler_boundary_L", "euler_boundary_tau",
    "heun_boundary_LT", "heun_boundary_L", "lemma1_bound", "PathRho", "path_rho",
    "PathExtremes", "path_extremes",
]

_INV_E = math.exp(-1.0)
_HALLEY_MAX_ITER = 64


# --------------------------------------------------------------------------- Lambert W
def _w0_initial(x: np.ndarray, real_branch: np.ndarray) -> np.ndarray:
    """Starting values for Halley's iteration on the principal branch.

    The regions are those of scipy.special.lambertw (Corless et al. 1996): the branch-point
    series near −1/e, log(1 + x) around 0, and the asymptotic log x − log log x elsewhere
    (complex logarithms, so that real x < −1/e starts off the real axis). ``real_branch``
    marks real x ≥ −1/e: their start is real, so that the iteration stays real, even where
    e·x + 1 rounds below 0 next to the branch point.
    """
    w = np.empty_like(x)
    # near the branch point −1/e: the series in p = sqrt(2(e·x + 1)) (Corless et al. (4.22))
    near = np.abs(x + _INV_E) < 0.3
    q = 2.0 * (math.e * x[near] + 1.0)
    q = np.where(real_branch[near], np.maximum(q.real, 0.0) + 0j, q)
    p = np.sqrt(q)
    w[near] = -1.0 + p * (1.0 + p * (-1.0 / 3.0 + p * (11.0 / 72.0 + p * (-43.0 / 540.0))))
    re, im = x.real, np.abs(x.imag)
    mid = ~near & (re > -1.0) & (re < 1.5) & (im < 1.0) & (re > -2.5 * im - 0.2)
    w[mid] = np.log1p(x[mid])
    far = ~near & ~mid
    l1 = np.log(x[far])
    w[far] = l1 - np.log(l1)
    return w


def lambert_w0(x: Any) -> np.ndarray:
    """Principal branch W0 of the Lambert W function, w·e^w = x.

    Parameters
    ----------
    x : array_like
        Real (or complex) arguments. For real x ≥ −1/e the result is real (returned with a zero
        imaginary part); for real x < −1/e it is the complex value on the upper side of the
        branch cut (Im w ∈ (0, π)), as ``scipy.special.lambertw(x, 0)`` returns.

    Returns
    -------
    numpy.ndarray of complex128, the shape of ``x``.

    Notes
    -----
    Halley's iteration on f(w) = w e^w − x (Corless et al. 1996, (5.9)), vectorised over the
    array, from a branch-point series near −1/e, log(1 + x) near 0 and the asymptotic series
    elsewhere; it stops when a step is below 4·eps·(1 + |w|). Near the branch point W
    has a square-root singularity: the result is then only as accurate as the argument allows,
    about eps/sqrt(2|e·x + 1|) in absolute terms. For Lτ > 1/e the rightmost root of
    s = −L e^{−sτ} is complex, hence the complex arithmetic throughout.
    """
    x = np.asarray(x)
    z = x.astype(np.complex128)
    flat = z.ravel()
    real_branch = np.zeros(flat.shape, bool) if np.iscomplexobj(x) else flat.real >= -_INV_E
    w = _w0_initial(flat, real_branch)
    active = np.ones(flat.shape, bool)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        for _ in range(_HALLEY_MAX_ITER):
            if not active.any():
                break
            wa, xa = w[active], flat[active]
            ew = np.exp(wa)
            f = wa * ew - xa
            wp1 = wa + 1.0
            step = f / (ew * wp1 - (wa + 2.0) * f / (2.0 * wp1))
            step = np.where(f == 0, 0.0, step)  # exact hit (e.g. x = 0, or x = −1/e at w = −1)
            ok = np.isfinite(step)
            new = np.where(ok, wa - step, wa)
            done = ~ok | (np.abs(step) <= 4 * np.finfo(float).eps * (1.0 + np.abs(new)))
            w[active] = new
            idx = np.flatnonzero(active)
            active[idx[done]] = False
    # x exactly at the branch point: W0(−1/e) = −1
    w = np.where(flat == -_INV_E, -1.0 + 0j, w)
    w = np.where(real_branch, w.real + 0j, w)  # already real; drops a −0.0 imaginary part
    return w.reshape(z.shape)


# --------------------------------------------------------------------------- continuous time
def rightmost_root(L: Any, tau: Any) -> np.ndarray:
    """Rightmost characteristic root s* of e'(t) = −L e(t − τ): s* = W0(−Lτ)/τ.

    Parameters
    ----------
    L : array_like
        Observer gain, 1/s (L ≥ 0).
    tau : array_like
        Delay, s (τ ≥ 0). For τ = 0 the equation is e' = −L e and s* = −L.

    Returns
    -------
    numpy.ndarray of complex128 (broadcast shape of L and tau), in 1/s.

    Notes
    -----
    Hayes (1950); Asl & Ulsoy (2003) for the Lambert W form; Shinozaki & Mori (2006) for the
    principal branch being the rightmost root. For Lτ > 1/e the root is one of a complex pair
    (the error oscillates with angular frequency |Im s*|).
    """
    L, tau = np.broadcast_arrays(np.asarray(L, float), np.asarray(tau, float))
    with np.errstate(divide="ignore", invalid="ignore"):
        s = lambert_w0(-L * tau) / np.where(tau > 0, tau, 1.0)
    return np.where(tau > 0, s, -L + 0j)


def decay_rate(L: Any, tau: Any) -> np.ndarray:
    """Re s* = Re W0(−Lτ)/τ (1/s): negative where e' = −L e(t − τ) decays, as e^{Re s*·t}."""
    return np.real(rightmost_root(L, tau))


def continuous_boundary() -> float:
    """Critical Lτ of e' = −L e(t − τ): stable iff 0 < Lτ < π/2 (Hayes 1950; Lemma 2)."""
    return math.pi / 2


# --------------------------------------------------------------------------- discrete time
def _split(N: float) -> tuple[int, float]:
    """A delay of N steps as whole steps and a fraction, snapping to a whole step within
    1e-9 (tau/dt of a whole number of steps is rarely an exact float)."""
    n = math.floor(N)
    f = N - n
    if f > 1 - 1e-9:
        return n + 1, 0.0
    if f < 1e-9:
        return n, 0.0
    return n, f


def _char_poly(a: float, N: float, integrator: str = "euler") -> np.ndarray:
    """Coefficients (highest power first) of the scheme's characteristic polynomial."""
    if integrator == "heun":
        return _heun_char_poly(a, N)
    if integrator != "euler":
        raise ValueError(f"integrator={integrator!r}: must be 'euler' or 'heun'")
    n, f = _split(N)
    if f == 0.0:  # z^{n+1} − z^n + a
        c = np.zeros(n + 2)
        c[0], c[1] = 1.0, -1.0
        c[-1] += a
        return c
    c = np.zeros(n + 3)  # z^{n+2} − z^{n+1} + a(1 − f) z + a f
    c[0], c[1] = 1.0, -1.0
    c[-2] += a * (1.0 - f)
    c[-1] += a * f
    return c


def _polish(c: np.ndarray, z: np.ndarray, iters: int = 3) -> np.ndarray:
    """A few Newton steps on the roots of polynomial c (companion eigenvalues lose digits)."""
    dc = np.polyder(c)
    for _ in range(iters):
        d = np.polyval(dc, z)
        step = np.where(d != 0, np.polyval(c, z) / np.where(d != 0, d, 1), 0)
        z = z - step
    return z


def discrete_roots(L: float, tau: float, dt: float, integrator: str = "euler") -> np.ndarray:
    """Roots of the characteristic polynomial of the simulated error recursion.

    Parameters
    ----------
    L, tau, dt : float
        Gain (1/s), delay (s) and step (s); the delay is N = tau/dt steps, possibly fractional
        (then the linear-interpolation recursion of the module docstring).
    integrator : {"euler", "heun"}
        The simulated scheme (the ``integrator`` parameter); for Heun see
        :func:`heun_boundary_LT`.

    Returns
    -------
    numpy.ndarray of complex128, sorted by decreasing modulus.
    """
    c = _char_poly(float(L) * float(dt), float(tau) / float(dt), integrator)
    z = _polish(c, np.roots(c).astype(complex))
    return z[np.argsort(-np.abs(z), kind="stable")]


def discrete_rate(L: Any, tau: Any, dt: Any, integrator: str = "euler") -> np.ndarray:
    """Growth rate per second log|z_max|/dt of the dominant root of the simulated scheme
    (forward Euler by default; ``integrator="heun"``: :func:`heun_boundary_LT`).

    The exact counterpart of :func:`decay_rate` for the simulated scheme: with τ̂ = τ and no
    noise the simulated error obeys e_{k+1} = e_k − L·dt·e_{k−N} (N = τ/dt; fractional N as in
    the module docstring), whose modes are z^k = e^{k·log z}; the dominant one sets the rate.

    Parameters
    ----------
    L, tau, dt : array_like
        Broadcast together; evaluated element by element with ``numpy.roots``.

    Returns
    -------
    numpy.ndarray of float (1/s): negative for a decaying error, positive for a growing one.
    """
    L, tau, dt = np.broadcast_arrays(np.asarray(L, float), np.asarray(tau, float),
                                     np.asarray(dt, float))
    out = np.empty(L.shape)
    for i in np.ndindex(L.shape):
        z = discrete_roots(L[i], tau[i], dt[i], integrator)[0]
        out[i] = math.log(abs(z)) / dt[i]
    return out


def _boundary_a(N: Any) -> np.ndarray:
    """Critical a = L·dt of the Euler scheme with a delay of N (≥ 0) steps, vectorised.

    Whole N: 2 sin(π/(4N + 2)) (Levin & May 1976). Fractional N = n + f: D-decomposition of
    z^{n+2} − z^{n+1} + a((1 − f)z + f). A root is on the unit circle, z = e^{iω}, where
    a = g(ω) = z^{n+1}(1 − z)/((1 − f)z + f) is real and positive. |g| = 2 sin(ω/2)/|(1 − f)z + f|
    increases with ω on (0, π], and for small a > 0 every root is inside (one near 1 − a, the
    others near 0), so the boundary is g at the smallest ω with arg g(ω) = 0:
    Φ(ω) = (n + 3/2)ω − π/2 − φ(ω) = 0, φ(ω) = arg((1 − f)e^{iω} + f) ∈ [0, ω]. Hence
    ω* ∈ [π/(2n + 3), π/(2n + 1)], where Φ' ≥ n + 1/2 > 0 for n ≥ 1 (bisection). For n = 0 the
    polynomial is the quadratic z² + (a(1 − f) − 1)z + a f: a complex pair reaches |z| = 1 at
    a = 1/f, a real root reaches z = −1 at a = 2/(1 − 2f) (f < 1/2); the boundary is the smaller
    one that is valid.
    """
    shape = np.shape(N)
    N = np.atleast_1d(np.asarray(N, float)).ravel()
    n = np.floor(N)
    f = N - n
    up = f > 1 - 1e-9  # tau/dt of a whole number of steps is rarely an exact float
    n, f = np.where(up, n + 1, n), np.where(up | (f < 1e-9), 0.0, f)
    out = 2.0 * np.sin(np.pi / (4 * n + 2))  # whole N, including N = 0 (a < 2)
    frac = (f > 0) & (n >= 1)
    if frac.any():
        nn, ff = n[frac], f[frac]
        lo, hi = np.pi / (2 * nn + 3), np.pi / (2 * nn + 1)
        for _ in range(60):  # bisection on Φ, to below 1e-16 rad
            mid = 0.5 * (lo + hi)
            phi = np.arctan2((1 - ff) * np.sin(mid), (1 - ff) * np.cos(mid) + ff)
            neg = (nn + 1.5) * mid - np.pi / 2 - phi < 0
            lo, hi = np.where(neg, mid, lo), np.where(neg, hi, mid)
        om = 0.5 * (lo + hi)
        out[frac] = 2 * np.sin(om / 2) / np.abs((1 - ff) * np.exp(1j * om) + ff)
    zero = (f > 0) & (n == 0)
    if zero.any():
        ff = f[zero]
        a_pair = 1.0 / ff
        pair_ok = (a_pair * (1 - ff) - 1) ** 2 - 4 * a_pair * ff < 0
        with np.errstate(divide="ignore"):
            a_real = np.where(ff < 0.5, 2.0 / (1 - 2 * ff), np.inf)
        out[zero] = np.minimum(np.where(pair_ok, a_pair, np.inf), a_real)
    return out.reshape(shape)


def euler_boundary_LT(N: Any) -> np.ndarray:
    """Critical Lτ of the forward-Euler scheme with a delay of N = τ/dt steps.

    For whole N: (Lτ)_crit = 2N sin(π/(4N + 2)) (Levin & May 1976): 1.4946 at N = 10,
    1.5630 at N = 100, π/2 − π/(4N) + O(N⁻²) for large N. For fractional N the boundary of the
    linear-interpolation recursion (module docstring), found where a root crosses the unit
    circle. N = 0 (no delay) gives 0: the boundary is then L·dt = 2, see :func:`euler_boundary_L`.

    Parameters
    ----------
    N : array_like of float ≥ 0

    Returns
    -------
    numpy.ndarray of float: stable iff 0 < L·τ < the returned value (for N > 0).
    """
    N = np.asarray(N, float)
    return N * _boundary_a(N)


def euler_boundary_L(tau: Any, dt: Any) -> np.ndarray:
    """Critical gain L (1/s) of the forward-Euler scheme for a delay ``tau`` at step ``dt``.

    N = tau/dt steps, fractional N treated exactly as the simulator does (linear interpolation,
    module docstring); stable iff 0 < L < the returned value. For tau = 0 it is 2/dt.
    """
    tau, dt = np.broadcast_arrays(np.asarray(tau, float), np.asarray(dt, float))
    return _boundary_a(tau / dt) / dt


def euler_boundary_tau(L: Any, dt: float, tau_max: float = 10.0) -> np.ndarray:
    """Critical delay τ (s) of the forward-Euler scheme for a gain ``L`` at step ``dt``: the
    inverse of :func:`euler_boundary_L`, which falls monotonically in τ; stable iff
    τ < the returned value (NaN where L lies outside the boundary over [dt, tau_max])."""
    L = np.asarray(L, float)
    taus = np.geomspace(dt, tau_max, 4000)
    crit = euler_boundary_L(taus, dt)
    order = np.argsort(crit)
    return np.interp(L, crit[order], taus[order], left=np.nan, right=np.nan)


# --------------------------------------------------------------------------- Heun
def _heun_char_poly(a: float, N: float) -> np.ndarray:
    """Coefficients (highest power first) of Heun's characteristic polynomial (see
    :func:`heun_boundary_LT`)."""
    n, f = _split(N)
    if n == 0:  # the second stage reads the predicted sample: a quadratic
        return np.array([1.0, -1.0 + 0.5 * a * (2.0 - f - a * (1.0 - f) ** 2),
                         0.5 * a * f * (1.0 - a * (1.0 - f))])
    if f == 0.0:  # z^{n+1} − z^n + (a/2)(z + 1)
        c = np.zeros(n + 2)
        c[0], c[1] = 1.0, -1.0
        c[-2] += 0.5 * a
        c[-1] += 0.5 * a
        return c
    c = np.zeros(n + 3)  # z^{n+2} − z^{n+1} + (a/2)((1 − f)z² + z + f)
    c[0], c[1] = 1.0, -1.0
    c[-3] += 0.5 * a * (1.0 - f)
    c[-2] += 0.5 * a
    c[-1] += 0.5 * a * f
    return c


def _heun_boundary_a(N: Any) -> np.ndarray:
    """Critical a = L·dt of Heun's scheme with a delay of N (≥ 0) steps, vectorised.

    N = n + f with n ≥ 1: a root is on the unit circle, z = e^{iω}, where
    a = g(ω) = −2 z^{n+1}(z − 1)/((z + 1)((1 − f)z + f)) = −2i tan(ω/2) z^{n+1}/((1 − f)z + f)
    is real and positive ((1 − f)z² + z + f = (z + 1)((1 − f)z + f); z = −1 is never a root).
    |g| increases with ω on (0, π) and for small a > 0 every root is inside (one near 1 − a,
    the others near 0), so the boundary is |g| at the smallest ω > 0 with
    Φ(ω) = (n + 1)ω − π/2 − φ(ω) = 0, φ(ω) = arg((1 − f)e^{iω} + f) ∈ [0, ω]. Hence
    ω* ∈ [π/(2n + 2), π/(2n)], where 0 ≤ φ' ≤ 1 (cos ω ≥ 0), so Φ' ≥ n > 0 (bisection).
    Whole N = n: ω* = π/(2n), a* = 2 tan(π/(4n)). For n = 0 the polynomial is a quadratic
    z² + c1 z + c0 (:func:`_heun_char_poly`), stable iff |c0| < 1 and |c1| < 1 + c0 (Jury):
    the boundary is the smallest a > 0 where one of these polynomials in a changes sign
    (a = 2 for N = 0, Heun's interval on the negative real axis).
    """
    shape = np.shape(N)
    N = np.atleast_1d(np.asarray(N, float)).ravel()
    n = np.floor(N)
    f = N - n
    up = f > 1 - 1e-9  # tau/dt of a whole number of steps is rarely an exact float
    n, f = np.where(up, n + 1, n), np.where(up | (f < 1e-9), 0.0, f)
    out = np.empty(N.shape)
    whole = (f == 0) & (n >= 1)
    out[whole] = 2.0 * np.tan(np.pi / (4 * n[whole]))
    frac = (f > 0) & (n >= 1)
    if frac.any():
        nn, ff = n[frac], f[frac]
        lo, hi = np.pi / (2 * nn + 2), np.pi / (2 * nn)
        for _ in range(60):  # bisection on Φ, to below 1e-16 rad
            mid = 0.5 * (lo + hi)
            phi = np.arctan2((1 - ff) * np.sin(mid), (1 - ff) * np.cos(mid) + ff)
            neg = (nn + 1) * mid - np.pi / 2 - phi < 0
            lo, hi = np.where(neg, mid, lo), np.where(neg, hi, mid)
        om = 0.5 * (lo + hi)
        out[frac] = 2 * np.tan(om / 2) / np.abs((1 - ff) * np.exp(1j * om) + ff)
    for i in np.flatnonzero(n == 0):
        ff = f[i]
        g = 1.0 - ff
        # c0 = (a/2) f (1 − a g),  c1 = −1 + (a/2)(2 − f − a g²), as polynomials in a
        c0 = np.array([-0.5 * ff * g, 0.5 * ff, 0.0])
        c1 = np.array([-0.5 * g * g, 0.5 * (2.0 - ff), -1.0])
        one = np.array([0.0, 0.0, 1.0])
        candidates = []
        for poly in (one - c0, one + c0, one + c0 - c1, one + c0 + c1):
            poly = np.trim_zeros(poly, "f")
            if poly.size > 1:
                r = np.roots(poly)
                candidates += [x.real for x in r if abs(x.imag) < 1e-12 and x.real > 1e-12]
        out[i] = min(candidates)
    return out.reshape(shape)


def heun_boundary_LT(N: Any) -> np.ndarray:
    """Critical Lτ of Heun's scheme (``integrator = "heun"``) with a delay of N = τ/dt steps.

    Heun's second stage evaluates the right-hand side at t_{k+1} on the Euler prediction,
    reading the delay lines there, so e' = −L e(t − τ) becomes

        e_{k+1} = e_k − (a/2)·[e(t_k − τ) + e(t_{k+1} − τ)],      a = L·dt,

    both delayed values linearly interpolated (N = n + f): for n ≥ 1 they are stored samples
    and the characteristic polynomial is z^{n+2} − z^{n+1} + (a/2)((1 − f)z² + z + f); for
    n = 0 the second read takes the predicted sample e_k − a((1 − f)e_k + f e_{k−1}).

    For whole N ≥ 1 the boundary is (Lτ)_crit = 2N tan(π/(4N)) = π/2 + π³/(96N²) + O(N⁻⁴):
    above π/2, by O(dt²) where Euler's 2N sin(π/(4N + 2)) is below by O(dt) (2 at N = 1,
    1.5740 at N = 10, 1.57083 at N = 100). Fractional N: the same D-decomposition
    (:func:`_heun_boundary_a`). N = 0 (no delay) gives 0: the boundary is then L·dt = 2, see
    :func:`heun_boundary_L`.

    Parameters
    ----------
    N : array_like of float ≥ 0

    Returns
    -------
    numpy.ndarray of float: stable iff 0 < L·τ < the returned value (for N > 0).
    """
    N = np.asarray(N, float)
    return N * _heun_boundary_a(N)


def heun_boundary_L(tau: Any, dt: Any) -> np.ndarray:
    """Critical gain L (1/s) of Heun's scheme for a delay ``tau`` at step ``dt`` (2/dt for
    tau = 0); stable iff 0 < L < the returned value."""
    tau, dt = np.broadcast_arrays(np.asarray(tau, float), np.asarray(dt, float))
    return _heun_boundary_a(tau / dt) / dt


# --------------------------------------------------------------------------- Lemma 1
def lemma1_bound(rho1: Any, rho2: Any) -> np.ndarray:
    """Lemma 1's gain bound 2ρ2/ρ1² (s²/rad): finite-time convergence of τ̂ for G above it.

    With σ = w(t − τ) − w(t − τ̂) and τ̂' = −G w'(t − τ̂) sign σ,
    σσ' ≤ (2ρ2 − Gρ1²)|σ| whenever ρ1 ≤ |w'| ≤ ρ2.

    Notes
    -----
    The bound is for continuous time. In the simulated (forward-Euler) closed loop two more
    conditions limit G from above (measured in ``tests/test_theory.py``):

    * one step of τ̂, G·|w'|·dt, should fit in the τ̂ band: τ̂ chatters by about a step;
    * the echo gain g = G·dt·k2·L3·max|w| must stay below 1: a step δ of τ̂ moves the
      observer's read θ̂(t − τ̂) by w·δ, hence θ̂ by dt·L3·w·δ and w by k2 times that
      (∂w/∂θ̂ = −k2 in (19)); the jump comes back to the estimator as a spike of w' and a new
      step g·δ. For g ≳ 1 the excursions of τ̂ grow to tens of ms.

    With the paper's gains (k2 = 25, L3 = 10) at dt = 1 ms and |w| ≤ 1.22 rad/s the second one
    caps G near 3.3 s²/rad. On the default path (ρ2 = 1.59 rad/s²) the bound 2ρ2/ρ1² is
    below that only for a hold threshold ρ1 ≳ 0.98 rad/s², which leaves the estimator active
    6 % of the time (the bound is 12.7 at 0.5 rad/s², active 33 %).
    """
    return 2.0 * np.asarray(rho2, float) / np.asarray(rho1, float) ** 2


class PathRho(NamedTuple):
    """The bounds of Lemma 1 measured on a reference path."""

    rho1: float  # min |w_r'| over the samples where |w_r'| > threshold, rad/s²
    rho2: float  # max |w_r'| over the path, rad/s²
    active_fraction: float  # fraction of the samples where |w_r'| > threshold


def path_rho(trajectory: str = "bezier", params_dict: Mapping[str, Any] | None = None,
             duration: float | None = None, dt: float = 1e-3,
             threshold: float = 1e-3) -> PathRho:
    """ρ1, ρ2 of Lemma 1 on the reference path, and how often |w_r'| exceeds ``threshold``.

    Parameters
    ----------
    trajectory : str
        The reference path (:data:`jaxsim.model.paths.TRAJECTORIES`).
    params_dict : mapping, optional
        Parameters over the defaults (path parameters such as ``eight_A``).
    duration : float, optional
        Sampled horizon [0, duration), s; default 20 s (one period of the bezier path).
    dt : float
        Sampling step, s; w_r' is the central finite difference (``numpy.gradient``) of w_r.
    threshold : float
        Remark 4's hold threshold (rad/s²): the estimator runs only where |w'| > threshold, so
        ρ1 is taken over those samples.

    Returns
    -------
    PathRho (rho1 = nan where |w_r'| never exceeds the threshold, e.g. on a circle).

    Notes
    -----
    On the default bezier path (a C² cubic B-spline) w_r' jumps at the knots, every 2 s; the
    finite difference smears each jump over one sample.
    """
    r = params.resolve(dict(params_dict or {}, trajectory=trajectory))
    if duration is None:
        duration = paths.BEZIER_PERIOD
    p = params.Params(*(np.float64(r[k]) for k in params.TRACED_KEYS))
    t = np.arange(0.0, float(duration), float(dt))
    with x64():
        w = np.asarray(paths.yaw_rate(paths.reference(trajectory, p, t)), float)
    dw = np.abs(np.gradient(w, float(dt)))
    active = dw > threshold
    rho1 = float(dw[active].min()) if active.any() else math.nan
    return PathRho(rho1=rho1, rho2=float(dw.max()), active_fraction=float(active.mean()))


class PathExtremes(NamedTuple):
    """The reference path's top speed and yaw rate: what an actuator limit must allow."""

    v_max: float  # max v_r, m/s
    w_max: float  # max |w_r|, rad/s


def path_extremes(trajectory: str = "bezier", params_dict: Mapping[str, Any] | None = None,
                  duration: float | None = None, dt: float = 1e-3) -> PathExtremes:
    """max v_r and max |w_r| of the reference path over [0, duration) (default 20 s, one
    period of the bezier path), sampled every ``dt`` s (0.88 m/s and 1.22 rad/s on the
    default path)."""
    r = params.resolve(dict(params_dict or {}, trajectory=trajectory))
    p = params.Params(*(np.float64(r[k]) for k in params.TRACED_KEYS))
    t = np.arange(0.0, float(paths.BEZIER_PERIOD if duration is None else duration), float(dt))
    with x64():
        f = paths.reference(trajectory, p, t)
        v = np.asarray(paths.speed(f), float)
        w = np.asarray(paths.yaw_rate(f), float)
    return PathExtremes(v_max=float(v.max()), w_max=float(np.abs(w).max()))
