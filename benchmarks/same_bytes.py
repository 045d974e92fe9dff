"""Are two result files the same numbers, bit for bit? What an engine change that must not
change numbers is checked with.

    python benchmarks/same_bytes.py A.h5 B.h5

Compares every dataset (path, shape, dtype, fill value, dimension scales, attributes and the
bytes of its data; object datasets by their values) and the root's attributes but ``created``.
Prints ``identical`` and exits 0, or ``DIFFER``, the datasets that differ (with how many
elements and the largest relative difference where numeric) and exits 1. Sweep both files
from the same study and seed, with the code before and after the change, e.g.
``JAXSIM_CACHE_DIR=off jaxsim sweep studies/tau_L.toml --set duration=0.4 -o A.h5``.
"""

from __future__ import annotations

import sys

import h5py
import numpy as np

SKIP_ATTRS = ("created", "DIMENSION_LIST", "REFERENCE_LIST")


def describe(path: str) -> dict:
    """{name: (metadata, data)} of every dataset, and the root's attributes under ``/``."""
    out = {}
    with h5py.File(path, "r") as f:
        def visit(name, obj):
            if isinstance(obj, h5py.Dataset):
                dims = [[s.name for s in d.values()] for d in obj.dims] if obj.ndim else []
                meta = (obj.shape, str(obj.dtype), repr(obj.fillvalue), repr(dims),
                        sorted((k, repr(v)) for k, v in obj.attrs.items() if k not in SKIP_ATTRS))
                out[name] = (meta, obj[()])
        f.visititems(visit)
        out["/"] = (sorted((k, repr(v)) for k, v in f.attrs.items() if k not in SKIP_ATTRS), None)
    return out


def _same(x, y) -> bool:
    if isinstance(x, np.ndarray) and x.dtype.kind == "O":
        return isinstance(y, np.ndarray) and repr(x.tolist()) == repr(y.tolist())
    if isinstance(x, np.ndarray):
        return isinstance(y, np.ndarray) and x.dtype == y.dtype and x.tobytes() == y.tobytes()
    return repr(x) == repr(y)


def differences(a: str, b: str) -> list[str]:
    """One line per dataset (or attribute set) that differs between files ``a`` and ``b``."""
    da, db = describe(a), describe(b)
    lines = [f"{name}: only in {a if name in da else b}" for name in sorted(set(da) ^ set(db))]
    for name in sorted(set(da) & set(db)):
        (ma, xa), (mb, xb) = da[name], db[name]
        if ma != mb:
            lines.append(f"{name}: metadata differ")
        elif not _same(xa, xb):
            line = f"{name}: data differ"
            if isinstance(xa, np.ndarray) and xa.dtype.kind in "fiu" and xa.shape == xb.shape:
                fa, fb = xa.astype(float), xb.astype(float)
                both_nan = np.isnan(fa) & np.isnan(fb)
                diff = (fa != fb) & ~both_nan
                fin = diff & np.isfinite(fa) & np.isfinite(fb)
                rel = (np.abs(fa - fb)[fin] / np.maximum(np.abs(fa[fin]), 1e-300)).max() \
                    if fin.any() else 0.0
                line += f" in {int(diff.sum())} of {xa.size} elements (largest relative {rel:.2g})"
            lines.append(line)
    return lines


def main() -> int:
    if len(sys.argv) != 3:
        print("usage: python benchmarks/same_bytes.py A.h5 B.h5", file=sys.stderr)
        return 2
    lines = differences(sys.argv[1], sys.argv[2])
    print("identical" if not lines else "DIFFER\n" + "\n".join(lines))
    return 1 if lines else 0


if __name__ == "__main__":
    sys.exit(main())
