"""sin and cos of one angle together, as polynomials (Cephes' kernels).

The closed loop needs cos and sin of θ and of θ̂ every step; XLA evaluates jnp.sin and jnp.cos
separately, each with its own range reduction, which made them the largest single cost of the
step when they were used. One shared Cody–Waite reduction to [−π/4, π/4] and the two short minimax polynomials
of Cephes (Moshier, *Methods and Programs for Mathematical Functions*, 1989) cost a third of
that. Accuracy (tests/test_trig.py): within 1.5 ulp-of-1 of numpy in float32 and 4e-16 in
float64 for |x| ≤ 1000 rad; angles beyond that only occur in diverged trials.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

# π/2 split so that k·P1 and k·P2 are exact for the k that occur (Cephes' DP1..DP3, doubled)
_PIO2_F32 = (1.5703125, 4.837512969970703125e-4, 7.54978995489188216e-8)
_PIO2_F64 = (1.57079625129699707031e0, 7.54978941586159635335e-8, 5.39030285815811905290e-15)
_SIN_F32 = (-1.9515295891e-4, 8.3321608736e-3, -1.6666654611e-1)
_COS_F32 = (2.443315711809948e-5, -1.388731625493765e-3, 4.166664568298827e-2)
_SIN_F64 = (1.58962301576546568060e-10, -2.50507477628578072866e-8, 2.75573136213857245213e-6,
            -1.98412698295895385996e-4, 8.33333333332211858878e-3, -1.66666666666666307295e-1)
_COS_F64 = (-1.13585365213876817300e-11, 2.08757008419747316778e-9, -2.75573141792967388112e-7,
            2.48015872888517045348e-5, -1.38888888888730564116e-3, 4.16666666666665929218e-2)


def coefficients(dtype) -> tuple[tuple, tuple, tuple]:
    """(π/2 split in three, sin's and cos's polynomial coefficients) for float32 or float64:
    what another implementation of :func:`sincos` (the bench's Numba kernels) computes with."""
    if np.dtype(dtype) == np.float64:
        return _PIO2_F64, _SIN_F64, _COS_F64
    return _PIO2_F32, _SIN_F32, _COS_F32


def _horner(coeffs, z):
    acc = coeffs[0]
    for c in coeffs[1:]:
        acc = acc * z + c
    return acc


def sincos(x):
    """(sin x, cos x) for a float32 or float64 array."""
    x = jnp.asarray(x)
    f64 = x.dtype == jnp.float64
    p1, p2, p3 = _PIO2_F64 if f64 else _PIO2_F32
    k = jnp.round(x * (2 / np.pi))
    r = ((x - k * p1) - k * p2) - k * p3
    z = r * r
    s = r + r * z * _horner(_SIN_F64 if f64 else _SIN_F32, z)
    c = 1 - 0.5 * z + z * z * _horner(_COS_F64 if f64 else _COS_F32, z)
    q = k.astype(jnp.int32) & 3
    sin = jnp.where(q == 0, s, jnp.where(q == 1, c, jnp.where(q == 2, -s, -c)))
    cos = jnp.where(q == 0, c, jnp.where(q == 1, -s, jnp.where(q == 2, -c, s)))
    return sin, cos
