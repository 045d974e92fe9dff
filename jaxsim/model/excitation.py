"""Whether a trial can excite the observer at all: without noise, a delay mismatch or an
initial estimation error the observer error (16) stays exactly zero, stable or not.

Plain NumPy on parameter values (no JAX): a study warns of such cells when it is loaded, and a
file's summary when it is read.
"""

from __future__ import annotations

import numpy as np

from . import registry


def excited(values) -> np.ndarray:
    """Whether the observer error can leave zero, per trial (numpy, not for jit).

    ``values`` maps parameter names to scalars or broadcastable arrays (a study's cells).
    With τ̂ ≡ τ, no noise, no initial estimation error, no delay jitter and frames (if any)
    compared at their capture time, q̂ starts equal to q and (16) then gives
    x̃' = v (cos θ − cos θ̂) − L1 x̃(t − τ), θ̃' = −L3 θ̃(t − τ) with zero history: the error
    stays exactly zero whatever L_i τ is, so a stability map of such trials maps nothing
    (an unstable observer reads "stable"). τ̂ ≡ τ holds with ``tau_known = 1``, or with
    τ̂(0) = τ and the oracle (σ ≡ 0 then); the differentiator's own error moves τ̂.
    """
    v = {k: np.asarray(x) for k, x in values.items()}
    # τ̂(0) within 1 µs of τ counts as τ: float32 cannot tell them apart near 0.1 s, and even
    # in float64 σ is then too small to excite anything
    same = np.abs(v["tau_hat0"].astype(float) - v["tau"].astype(float)) <= 1e-6
    tau_exact = (v["tau_known"] != 0) | (same & np.isin(v["w_source"], _true_w_forms()))
    quiet = ((v["noise_std"] == 0) & (v["eh0_x"] == 0) & (v["eh0_y"] == 0)
             & (v["eh0_theta_deg"] == 0) & (v["tau_jitter"] == 0)
             & ((v["frame_rate"] == 0) | (v["frame_age"] == "compensated")))
    return ~(tau_exact & quiet)


def _true_w_forms() -> list[str]:
    """The estimator forms that read the true w(t − τ) (σ ≡ 0 at τ̂ = τ: the oracle)."""
    forms = registry.components("estimator")
    return [c for c in forms if forms.entry(c).meta.get("reads_true_w")]
