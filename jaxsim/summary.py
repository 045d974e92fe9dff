"""Text for people: the metrics table of a run and the description of a result file."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any, Mapping

import numpy as np

UNITS = {"t_conv": "s", "t_tau": "s", "t_div": "s", "rms_error": "m", "peak_error": "m",
         "final_tau_hat": "s", "peak_v": "m/s", "peak_w": "rad/s"}


def _fmt(v: Any) -> str:
    if isinstance(v, (bool, np.bool_)):
        return "yes" if v else "no"
    v = float(v)
    return "never" if math.isinf(v) else f"{v:.4g}"


def outcome_table(outcome: Mapping[str, Any]) -> str:
    """The metrics of one run (SPEC §9), one per line."""
    width = max(map(len, outcome))
    rows = []
    for k, v in outcome.items():
        text = _fmt(v)
        unit = "" if text in ("never", "yes", "no") else UNITS.get(k, "")
        rows.append(f"{k:<{width}}  {text:>10} {unit}".rstrip())
    return "\n".join(rows)


def info(path: Path) -> str:
    from . import store

    with store.open_jaxsim(path) as f:
        kind = f.attrs["jaxsim_kind"]
        lines = [f"{path}: jaxsim {kind} file, jaxsim {f.attrs.get('jaxsim_version')}, "
                 f"jax {f.attrs.get('jax_version')}, created {f.attrs.get('created')}"]
        if kind == "run":
            t = f["t"][()]
            lines.append(f"  {len(t)} samples over [0, {t[-1]:g}] s, every {f.attrs['every']} "
                         f"steps; trajectory {f.attrs['trajectory']}")
            lines += ["  " + s for s in outcome_table(
                {k[7:]: f.attrs[k] for k in f.attrs if k.startswith("metric_")}).splitlines()]
            return "\n".join(lines)
        axes = [a for a in str(f.attrs["axes"]).split(",") if a]
        done = f["done"][()]
        lines.append(f"  study {f.attrs['study_name']!r}: {int(np.prod(done.shape))} cells × "
                     f"{f.attrs['trials_per_cell']} trials, seed {f.attrs['seed']}")
        for a in axes:
            v = f[a][()]
            vs = v.astype(str) if v.dtype.kind in "OSU" else v
            rng = (", ".join(map(str, vs)) if len(v) <= 6 or v.dtype.kind in "OSU"
                   else f"{v.min():g} … {v.max():g}")
            lines.append(f"  axis {a}: {len(v)} values [{rng}]")
        n_done = int(done.sum())
        state = "complete" if bool(f.attrs.get("complete")) else "incomplete (resume with " \
            "`jaxsim sweep STUDY --resume -o FILE`)"
        lines.append(f"  cells done: {n_done} of {done.size} — {state}")
        if n_done:
            sf = f["stable_fraction"][()][done.astype(bool)]
            lines.append(f"  stable fraction over done cells: {np.mean(sf):.3f}")
        return "\n".join(lines)
