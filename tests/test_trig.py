import jax.numpy as jnp
import numpy as np
import pytest

from jaxsim.model import trig


@pytest.mark.parametrize("dtype, tol", [
    # float32: half-ulp rounding of the inputs alone is ~6e-8·|x|; the kernels add ~1e-7
    (np.float32, 2e-7),
    # float64: Cephes kernels are within a few ulp of 1 (2.2e-16 each)
    (np.float64, 4e-16),
])
def test_sincos_matches_numpy(dtype, tol):
    x = np.concatenate([np.linspace(-1000, 1000, 200_001), np.linspace(-7, 7, 100_001),
                        [0.0, np.pi / 4, np.pi / 2, np.pi, -np.pi, 1e-8]]).astype(dtype)
    s, c = trig.sincos(jnp.asarray(x))
    ref = x.astype(np.float64)  # compare with the exact functions of the rounded inputs
    assert np.max(np.abs(np.asarray(s, np.float64) - np.sin(ref))) < tol * 1.5
    assert np.max(np.abs(np.asarray(c, np.float64) - np.cos(ref))) < tol * 1.5
    assert s.dtype == dtype and c.dtype == dtype
