"""The parameter namespace: names, units, defaults, allowed ranges, validation.

One flat namespace serves study files, ``--set key=value`` and HDF5 attributes. Every numeric
parameter is a *traced* leaf of :class:`Params`, so a sweep over any of them compiles once; the
few that change the compiled program (path kind, measurement source, dtype) are *static* and
live in :class:`Static`.
"""

from __future__ import annotations

import difflib
import math
from dataclasses import dataclass, replace
from typing import Any, Mapping, NamedTuple

import numpy as np

from ..errors import JaxsimError
from . import registry


@dataclass(frozen=True)
class Spec:
    """One parameter: default, unit, meaning, and the allowed range or choices."""

    default: Any
    unit: str
    doc: str
    lo: float = -math.inf
    hi: float = math.inf
    lo_open: bool = False  # lo itself not allowed
    choices: tuple[str, ...] = ()
    integer: bool = False
    allow_inf: bool = False  # +inf means "none" (e.g. no clipping)

    @property
    def is_choice(self) -> bool:
        return bool(self.choices)

    def allowed(self) -> str:
        if self.choices:
            return "one of " + ", ".join(repr(c) for c in self.choices)
        lo = "(" if self.lo_open else "["
        kind = "an integer" if self.integer else "a number"
        hi = "]" if self.allow_inf or self.hi != math.inf else ")"
        return f"{kind} in {lo}{_fmt(self.lo)}, {_fmt(self.hi)}{hi}"


def _fmt(x: float) -> str:
    return "inf" if x == math.inf else "-inf" if x == -math.inf else f"{x:g}"


PAPER_NOISE_STD = math.sqrt(0.001)  # sigma^2 = 0.001 in the paper (Section 4)

# The default G: chosen by measurement with τ off the 1 ms grid, the implicit sign step and the
# central w' (docs/estimator.md, "What changed, and the defaults"); the paper does not publish its value.
# G = 0.02 settles τ̂ in 0.24 s (median), as the paper's Figs. 9-10 (about 0.25 s); G = 0.05
# already loses trials with small delays under strong noise.
DEFAULT_G = 2e-2

# G's default per estimator form (w_source). The window forms' law has another unit (s/rad,
# its slope ∂σ/∂τ̂ is a difference of w, not w') and, its σ being a heading difference with
# the noise of two samples, a weaker pull per unit G near τ: at 0.02 they settle in 1–9 s
# depending on τ, at 0.1 in about 1 s everywhere (docs/estimator.md).
# The table is the estimator registry's (each form's `gain`, :mod:`.registry`).
FORM_GAIN = {c: registry.components("estimator").entry(c).meta["gain"]
             for c in registry.components("estimator")}

# The default noise rate: one noise sample per millisecond, held. The paper gives σ² and a bound,
# not a bandwidth; 1 kHz is what jaxsim's noise was at its default dt = 1 ms (so the default
# noise stream is unchanged there), and it no longer changes when dt does.
DEFAULT_NOISE_RATE = 1000.0

SPECS: dict[str, Spec] = {
    # --- integration and horizon
    "dt": Spec(1e-3, "s", "integration step", lo=0.0, hi=0.1, lo_open=True),
    "integrator": Spec("euler", "-", "time-stepping scheme of the whole loop: forward Euler "
                       "(first order) or Heun's explicit trapezoidal rule (second order, two "
                       "evaluations a step)", choices=registry.components("integrator").names()),
    "duration": Spec(20.0, "s", "simulated time", lo=0.0, hi=3600.0, lo_open=True),
    # --- delay and its estimator (7), (8), (10)
    "tau": Spec(0.1, "s", "true measurement delay τ", lo=0.0, hi=10.0),
    "tau_max": Spec(0.15, "s", "known bound on the delay; τ̂ is kept in [0, tau_max]",
                    lo=0.0, hi=10.0, lo_open=True),
    "tau_hat0": Spec(0.04, "s", "initial delay estimate τ̂(0), in [0, tau_max]", lo=0.0, hi=10.0),
    "tau_known": Spec(0.0, "-", "1: the observer is given the true τ (τ̂ ≡ τ, Lemma 2's "
                      "assumption) and the estimator is off; 0: τ̂ is estimated", lo=0.0, hi=1.0),
    "G": Spec(None, "s²/rad, s/rad", "sliding-mode delay-estimator gain (8), (10) (s²/rad; "
              "s/rad for the window forms); default by w_source: "
              + ", ".join(f"{k} {v:g}" for k, v in FORM_GAIN.items()), lo=0.0),
    "hold_until": Spec(None, "s", "τ̂ is held at tau_hat0 while t < hold_until "
                       "(default: tau_max, when the first delayed sample has surely arrived)",
                       lo=0.0),
    "release_band": Spec(0.05, "m", "release rule: after hold_until, τ̂ is held until the "
                         "controller's position error on its estimate, ‖(x_r − x̂, y_r − ŷ)‖, "
                         "first falls within release_band (the start transient is over); "
                         "inf = release at hold_until alone", lo=0.0, lo_open=True,
                         allow_inf=True),
    "dw_hold": Spec(1e-3, "rad/s²", "τ̂ is held while |w'(t − τ̂)| < dw_hold (Remark 4)", lo=0.0),
    "dw_filter": Spec(0.0, "s", "time constant of an optional low-pass on w'(t − τ̂); 0 = none",
                      lo=0.0),
    "sign_step": Spec("implicit", "-", "discretisation of sign(σ) in (10): `implicit` "
                      "(Acary & Brogliato: τ̂ stops where σ = 0 instead of stepping over it) or "
                      "`explicit` (the paper's τ̂ += −dt·G·w'·sign(σ), literally)",
                      choices=("implicit", "explicit")),
    "dw_scheme": Spec("central", "-", "difference for w'(t − τ̂): `central` over "
                      "[t − τ̂ − dt, t − τ̂ + dt], or `backward` over [t − τ̂ − dt, t − τ̂] (shares "
                      "the sample w(t − τ̂) with σ, which biases τ̂ upwards under noise); within a "
                      "step of the present (τ̂ < dt) the backward difference is used",
                      choices=("central", "backward")),
    "w_source": Spec("oracle", "-", "the delay estimator's form: `oracle`, σ = w(t − τ) − "
                     "w(t − τ̂) with the true delayed w (the paper's proof; no robot has it); "
                     "`differentiator`, the same σ with a super-twisting differentiator of the "
                     "noisy z_θ (Remark 3; lags under noise); `increments`, the measured heading "
                     "change over increment_window against the commanded one read at τ̂; "
                     "`washout`, z_θ and Θ = ∫w through the same high-pass (washout_time). "
                     "The last two need no differentiation and run on a robot",
                     choices=registry.components("estimator").names()),
    "increment_window": Spec(1.0, "s", "`increments`: the window W of σ_W = [z_θ(t) − "
                             "z_θ(t − W)] − [Θ(t − τ̂) − Θ(t − W − τ̂)], rounded to whole steps",
                             lo=0.0, lo_open=True, hi=100.0),
    "washout_time": Spec(1.0, "s", "`washout`: time constant 1/a of the high-pass s/(s + a) "
                         "applied to z_θ and to Θ = ∫w", lo=0.0, lo_open=True, hi=100.0),
    "diff_lipschitz": Spec(50.0, "rad/s²", "differentiator's bound on |θ''| = |w'| (Levant's L)",
                           lo=0.0, lo_open=True),
    # --- predictor observer (16)
    "L1": Spec(10.0, "1/s", "observer gain on x", lo=0.0, hi=1e4),
    "L2": Spec(10.0, "1/s", "observer gain on y", lo=0.0, hi=1e4),
    "L3": Spec(10.0, "1/s", "observer gain on θ", lo=0.0, hi=1e4),
    # --- controller (18), (19)
    "controller": Spec("flatness", "-", "the controller: `flatness`, the paper's flatness-based "
                       "dynamic feedback linearisation (18), (19) with gains k1, k2; a study's "
                       "`components` may register more (docs/api.md)",
                       choices=registry.components("controller").names()),
    "k1": Spec(150.0, "1/s²", "controller position gain", lo=0.0, hi=1e6),
    "k2": Spec(25.0, "1/s", "controller velocity gain", lo=0.0, hi=1e6),
    "v_min": Spec(0.01, "m/s", "guard of the division by v in w (sign kept)", lo=0.0, lo_open=True),
    # --- measurement noise (7)
    "noise_model": Spec("clipped_normal", "-", "the measurement noise model: `clipped_normal`, "
                  "N(0, noise_std²) clipped to [−noise_bound, noise_bound] (7)",
                  choices=registry.components("noise").names()),
    "noise_std": Spec(PAPER_NOISE_STD, "m, rad", "standard deviation σ of the measurement noise",
                      lo=0.0, hi=10.0),
    "noise_bound": Spec(0.02, "m, rad", "noise is clipped to [−noise_bound, noise_bound]; inf = "
                        "no clipping. The paper's σ = 0.0316 clipped at 0.02 = 0.63σ puts 52.7 % "
                        "of the samples on the bound: effective variance 2.7e-4 (27 % of σ²)",
                        lo=0.0, allow_inf=True),
    "noise_rate": Spec(DEFAULT_NOISE_RATE, "Hz", "one noise sample per 1/noise_rate seconds, "
                       "held in between (independent of dt); 0 = a new sample every step dt",
                       lo=0.0, hi=1e5),
    "seed": Spec(0, "-", "seed of the noise stream", lo=0, hi=2**32 - 1, integer=True),
    # --- initial conditions
    "e0_x": Spec(0.2, "m", "initial pose error x(0) − x_r(0)", lo=-100.0, hi=100.0),
    "e0_y": Spec(0.0, "m", "initial pose error y(0) − y_r(0)", lo=-100.0, hi=100.0),
    "e0_theta_deg": Spec(45.0, "deg", "initial heading error θ(0) − θ_r(0)", lo=-360.0, hi=360.0),
    "eh0_x": Spec(0.0, "m", "initial estimation error x̂(0) − z_x(0)", lo=-100.0, hi=100.0),
    "eh0_y": Spec(0.0, "m", "initial estimation error ŷ(0) − z_y(0)", lo=-100.0, hi=100.0),
    "eh0_theta_deg": Spec(0.0, "deg", "initial estimation error θ̂(0) − z_θ(0)",
                          lo=-360.0, hi=360.0),
    # --- reference path (3), (4)
    "trajectory": Spec("bezier", "-", "reference path",
                       choices=registry.components("trajectory").names()),
    "eight_A": Spec(2.0, "m", "`eight`: x_r = A sin(ωt), y_r = (A/2) sin(2ωt)", lo=0.0, lo_open=True),
    "eight_omega": Spec(0.25, "rad/s", "`eight`: ω", lo=0.0, lo_open=True),
    "circle_R": Spec(1.0, "m", "`circle`: x_r = R sin(ωt), y_r = R(1 − cos(ωt))",
                     lo=0.0, lo_open=True),
    "circle_omega": Spec(0.3, "rad/s", "`circle`: ω", lo=0.0, lo_open=True),
    # --- beyond the paper's assumptions (docs/model.md, "Beyond the paper")
    "frame_rate": Spec(0.0, "Hz", "camera frame rate: z is sampled at frames and held between "
                       "them; 0 = continuous measurement", lo=0.0, hi=1e4),
    "frame_age": Spec("compensated", "-", "held frames: `compensated`, each frame is compared "
                      "with the estimate at its own capture time (the loop knows how long ago "
                      "the frame arrived); `ignored`, compared with the live x̂(t − τ̂), so the "
                      "age of the frame adds to the delay", choices=("compensated", "ignored")),
    "tau_jitter": Spec(0.0, "s", "each frame's delay is τ + U(−tau_jitter, tau_jitter), clipped "
                       "to ≥ 0", lo=0.0, hi=10.0),
    "v_max": Spec(math.inf, "m/s", "actuator limit |v| ≤ v_max; inf = none", lo=0.0,
                  lo_open=True, allow_inf=True),
    "w_max": Spec(math.inf, "rad/s", "actuator limit |w| ≤ w_max; inf = none", lo=0.0,
                  lo_open=True, allow_inf=True),
    # --- metric thresholds (docs/model.md, "Metrics")
    "band_pos": Spec(0.05, "m", "position band of t_conv", lo=0.0, lo_open=True),
    "band_theta": Spec(0.1, "rad", "heading band of t_conv", lo=0.0, lo_open=True),
    "band_tau": Spec(0.005, "s", "band of t_tau on |τ̂ − τ|", lo=0.0, lo_open=True),
    "diverge_pos": Spec(10.0, "m", "a position error above this is divergence", lo=0.0,
                        lo_open=True),
    "rms_window": Spec(2.0, "s", "rms_error is taken over the last rms_window seconds", lo=0.0,
                       lo_open=True),
    # --- numerics
    "dtype": Spec("float32", "-", "floating-point type of the simulation",
                  choices=("float32", "float64")),
}

# the parameters that name a component of a registry table
COMPONENT_PARAMS = frozenset(registry.PARAMETER.values())
ALIASES = {"L": ("L1", "L2", "L3")}  # `L` sets all three observer gains


def members(name: str) -> tuple[str, ...]:
    """The parameters ``name`` sets: an alias's members (``L``: L1, L2, L3), or itself. The one
    place outside parsing where an alias is expanded."""
    return ALIASES.get(name, (name,))


def with_members(name: str) -> tuple[str, ...]:
    """``name`` and, for an alias, the parameters it sets: the names a study's key or axis
    ``name`` stands for (``L``: L, L1, L2, L3)."""
    return (name, *ALIASES.get(name, ()))


def spanning(resolved: Mapping[str, Any], values: Mapping[str, Any]) -> dict[str, Any]:
    """``resolved`` with each name of ``values`` (a swept axis, a searched bound, an edge's
    range; an alias for each of its members) taking all of its values at once, as a float
    array: what the relations between parameters and the static configuration (the longest
    delay line) are checked and sized over, so that they hold in every cell."""
    probe = dict(resolved)
    for name, v in values.items():
        for m in members(name):
            probe[m] = np.asarray(v, float)
    return probe


def named(names) -> set[str]:
    """Every name that ``names`` (keys or axes of a study) stand for, aliases with their
    members."""
    return {m for a in names for m in with_members(a)}


# a parameter left unset takes another's value, or (DERIVED_BY) a value looked up by it
DERIVED = {"hold_until": "tau_max", "G": "w_source"}
DERIVED_BY = {"G": FORM_GAIN}
STATIC_KEYS = ("trajectory", "w_source", "dtype", "sign_step", "dw_scheme", "frame_age",
               "integrator", "controller", "noise_model")
# Parameters added after result files existed: at these values they are left out of a study's
# fingerprint, so that a study keeps the fingerprint it had before the choice existed (a
# component's own parameters, :data:`EXTRA_KEYS`, at their defaults too)
QUIET_DEFAULTS = {"integrator": "euler", "controller": "flatness",
                  "noise_model": "clipped_normal"}
# the parameters that components from outside declared (name → "kind:name"), in the order
# registered: traced leaves of Params.extra
EXTRA_KEYS: dict[str, str] = {}
NON_TRACED = STATIC_KEYS + ("seed",)


class Params(NamedTuple):
    """Traced parameters of one trial or of a block of trials (leaves: scalars or [B] arrays).

    A scalar leaf is shared by the whole block, a [B] leaf varies across it: the step
    broadcasts either way, and shared leaves (e.g. an unswept path) are computed once per step.
    """

    dt: Any
    duration: Any
    tau: Any
    tau_max: Any
    tau_hat0: Any
    tau_known: Any
    G: Any
    hold_until: Any
    release_band: Any
    increment_window: Any
    washout_time: Any
    dw_hold: Any
    dw_filter: Any
    diff_lipschitz: Any
    L1: Any
    L2: Any
    L3: Any
    k1: Any
    k2: Any
    v_min: Any
    noise_std: Any
    noise_bound: Any
    noise_rate: Any
    e0_x: Any
    e0_y: Any
    e0_theta_deg: Any
    eh0_x: Any
    eh0_y: Any
    eh0_theta_deg: Any
    eight_A: Any
    eight_omega: Any
    circle_R: Any
    circle_omega: Any
    frame_rate: Any
    tau_jitter: Any
    v_max: Any
    w_max: Any
    band_pos: Any
    band_theta: Any
    band_tau: Any
    diverge_pos: Any
    rms_window: Any
    extra: Any = {}  # name → value of the parameters components declared (EXTRA_KEYS)


TRACED_KEYS = Params._fields[:-1]  # the built-in traced parameters (every field but extra)
assert set(TRACED_KEYS) | set(NON_TRACED) == set(SPECS), "Params and SPECS disagree"


def quiet_default(key: str, value: Any) -> bool:
    """Whether ``key`` at ``value`` is left out of a study's fingerprint (and a file made
    before the parameter existed reads as having it at this value): :data:`QUIET_DEFAULTS`
    and the components' own parameters at their defaults."""
    if key in QUIET_DEFAULTS:
        return value == QUIET_DEFAULTS[key]
    return key in EXTRA_KEYS and value == SPECS[key].default


def params_of(values: Mapping[str, Any], convert=lambda v: v) -> Params:
    """The Params of resolved ``values`` (one per name of SPECS), each leaf through
    ``convert`` (e.g. to an array of the dtype), the components' own in ``extra``."""
    return Params(*(convert(values[k]) for k in TRACED_KEYS),
                  extra={k: convert(values[k]) for k in EXTRA_KEYS})


def value_of(p: Params, name: str) -> Any:
    """A parameter's leaf of ``p``, a component's own (``extra``) or a field."""
    return p.extra[name] if name in p.extra else getattr(p, name)


def with_values(p: Params, values: Mapping[str, Any]) -> Params:
    """``p`` with the leaves of ``values`` replaced (fields and a component's own alike)."""
    extra = {k: v for k, v in values.items() if k in p.extra}
    fields = {k: v for k, v in values.items() if k not in p.extra}
    return p._replace(**fields, **({"extra": {**p.extra, **extra}} if extra else {}))


def leaves(p: Params) -> list:
    """The leaves of a Params in a fixed order: the fields, then ``extra`` by name."""
    return [*p[:-1], *(p.extra[k] for k in sorted(p.extra))]


def from_leaves(xs, extra_names) -> Params:
    """The inverse of :func:`leaves` for Params whose ``extra`` holds ``extra_names``."""
    xs = list(xs)
    n = len(TRACED_KEYS)
    return Params(*xs[:n], extra=dict(zip(sorted(extra_names), xs[n:])))


def _component_registered(c: "registry.Component") -> None:
    """A new component: its name joins the choices of the parameter that picks its kind,
    and its own parameters join SPECS (traced, in Params.extra)."""
    if c.kind in registry.PARAMETER:
        key = registry.PARAMETER[c.kind]
        if key in SPECS:
            SPECS[key] = replace(SPECS[key], choices=registry.components(c.kind).names())
    if c.kind == "estimator":
        FORM_GAIN[c.name] = float(c.meta.get("gain", DEFAULT_G))
    for name, spec in c.params.items():
        owner = f"{c.kind}:{c.name}"
        if not isinstance(spec, Spec):
            spec = Spec(**spec) if isinstance(spec, Mapping) else None
        if spec is None or spec.is_choice or not isinstance(spec.default, (int, float)):
            raise JaxsimError(f"register: {owner} parameter {name!r} must be a Spec (or its "
                              f"keyword arguments) with a numeric default")
        if name in ALIASES or (name in SPECS and EXTRA_KEYS.get(name) != owner):
            raise JaxsimError(f"register: {owner} parameter {name!r} is already a parameter; "
                              f"choose another name (e.g. {c.name}_{name})")
        SPECS[name] = spec
        EXTRA_KEYS[name] = owner
        try:
            check_value(name, spec.default, f"register: {owner} default")
        except JaxsimError:
            del SPECS[name], EXTRA_KEYS[name]
            raise


class Static(NamedTuple):
    """What changes the compiled program: hashable, passed to jit as a static argument."""

    trajectory: str
    w_source: str
    dtype: str
    n_steps: int  # length of the time scan (the longest horizon in the block)
    slots: int  # delay-line capacity, a power of two
    window_slots: int = 0  # capacity of the increments form's long lines (0: not used)
    framed: bool = False  # some trial samples z at a frame rate (frame_rate > 0)
    jittered: bool = False  # some trial has a per-frame random delay (tau_jitter > 0)
    saturated: bool = False  # some trial has a finite v_max or w_max
    noise_held: bool = False  # some trial holds its noise samples (noise_rate > 0)
    sign_step: str = "implicit"
    dw_scheme: str = "central"
    frame_age: str = "compensated"
    integrator: str = "euler"  # "euler" or "heun"
    controller: str = "flatness"  # the controller component (registry)
    noise: str = "clipped_normal"  # the noise component (registry)
    components: tuple[str, ...] = ()  # modules to import before tracing (a study's components)


def known_keys() -> list[str]:
    return sorted(set(SPECS) | set(ALIASES))


def unknown_key_error(key: str, where: str) -> JaxsimError:
    close = difflib.get_close_matches(key, known_keys(), n=1)
    hint = f"; did you mean {close[0]!r}?" if close else ""
    return JaxsimError(
        f"{where}: unknown parameter {key!r}{hint} Known: {', '.join(known_keys())}"
    )


def parse_value(key: str, text: str, where: str = "--set") -> Any:
    """Turn the text of ``--set key=value`` into the parameter's type (not yet range-checked)."""
    spec = spec_of(key, where)
    if spec.is_choice:
        return text.strip()
    try:
        x = float(text)
        return int(x) if spec.integer and x.is_integer() else x
    except (ValueError, OverflowError):
        raise JaxsimError(
            f"{where}: {key}={text!r} is not a number; {key} must be {spec.allowed()}"
        ) from None


def spec_of(key: str, where: str) -> Spec:
    """The spec of a parameter or alias (an alias has the spec of its first member)."""
    name = ALIASES[key][0] if key in ALIASES else key
    if name not in SPECS:
        raise unknown_key_error(key, where)
    return SPECS[name]


def check_value(key: str, value: Any, where: str) -> Any:
    """Validate one value against its spec; returns it normalised (float, int or str)."""
    spec = spec_of(key, where)
    if spec.is_choice:
        if not isinstance(value, str) or value not in spec.choices:
            more = (" (a study's `components`, or --components, names modules that register "
                    "more)" if key in COMPONENT_PARAMS else "")
            raise JaxsimError(f"{where}: {key}={value!r} is not allowed; {key} must be "
                              f"{spec.allowed()}{more}")
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise JaxsimError(f"{where}: {key}={value!r} is not a number; {key} must be "
                          f"{spec.allowed()}")
    try:
        x = float(value)
    except OverflowError:
        raise JaxsimError(f"{where}: {key}={value!r:.40} is out of range; {key} must be "
                          f"{spec.allowed()}") from None
    if math.isnan(x):
        raise JaxsimError(f"{where}: {key}=nan is not allowed; {key} must be {spec.allowed()}")
    below = x < spec.lo or (spec.lo_open and x == spec.lo)
    if below or x > spec.hi:
        raise JaxsimError(f"{where}: {key}={x:g} is out of range; {key} must be {spec.allowed()}")
    if spec.integer:
        if x != int(x):
            raise JaxsimError(f"{where}: {key}={x:g} is not an integer; {key} must be "
                              f"{spec.allowed()}")
        return int(x)
    if math.isinf(x) and not spec.allow_inf:
        raise JaxsimError(f"{where}: {key}={x:g} is not finite; {key} must be {spec.allowed()}")
    return x


def expand_aliases(values: Mapping[str, Any], where: str) -> dict[str, Any]:
    """``L`` becomes L1, L2, L3; giving an alias and one of its members at once is refused."""
    out: dict[str, Any] = {}
    for key, value in values.items():
        if key in ALIASES:
            for member in ALIASES[key]:
                if member in values:
                    raise JaxsimError(f"{where}: both {key!r} and {member!r} are given; "
                                      f"{key} sets {', '.join(ALIASES[key])} at once")
                out[member] = value
        else:
            out[key] = value
    return out


def resolve(values: Mapping[str, Any], where: str = "--set") -> dict[str, Any]:
    """Defaults overlaid with ``values``, aliases expanded, every value checked.

    Returns one value per name of SPECS (those of :data:`DERIVED` that are unset follow
    their source).
    """
    given = {k: check_value(k, v, where) for k, v in expand_aliases(values, where).items()}
    out = {k: s.default for k, s in SPECS.items()}
    out.update(given)
    derive(out, given)
    check_relations(out, where)
    return out


def derive(values: dict[str, Any], given) -> dict[str, Any]:
    """Set, in place, every parameter of :data:`DERIVED` whose name is not in ``given`` to
    its source's value (scalars or a block's arrays alike); returns ``values``."""
    for key, source in DERIVED.items():
        if key not in given:
            v = values[source]
            if key in DERIVED_BY:
                table = DERIVED_BY[key]
                v = (table[v] if isinstance(v, str) else
                     np.vectorize(lambda x: table[x.decode() if isinstance(x, bytes) else str(x)],
                                  otypes=[float])(v))
            values[key] = v
    return values


def derived_default(key: str) -> str:
    """How a derived parameter's default reads in the docs: its source, or the table."""
    if key in DERIVED_BY:
        return "by " + DERIVED[key] + ": " + ", ".join(f"{k} {v:g}"
                                                       for k, v in DERIVED_BY[key].items())
    return DERIVED[key]


def check_relations(p: Mapping[str, Any], where: str) -> None:
    """Conditions between parameters. Values may be scalars or 1-D arrays (a sweep's axes,
    combined as a full product grid): the extremes of each decide, so nothing is broadcast."""
    hi = lambda k: float(np.max(np.asarray(p[k], float)))  # noqa: E731
    lo = lambda k: float(np.min(np.asarray(p[k], float)))  # noqa: E731
    if hi("tau_hat0") > lo("tau_max"):
        raise JaxsimError(f"{where}: tau_hat0={hi('tau_hat0'):g} is above "
                          f"tau_max={lo('tau_max'):g}; tau_hat0 must be in [0, tau_max]")
    tau_known = np.asarray(p["tau_known"])
    if np.any((tau_known != 0) & (tau_known != 1)):
        raise JaxsimError(f"{where}: tau_known must be 0 or 1, not {tau_known}")
    for key in ("duration", "tau", "tau_max"):
        steps = hi(key) / lo("dt")
        if steps > 5e7:
            raise JaxsimError(f"{where}: {key}/dt = {steps:.3g} steps is more than 5e7; "
                              f"raise dt or shorten {key}")


def n_steps(duration: Any, dt: Any, dtype: str = "float64") -> np.ndarray:
    """Number of forward-Euler steps of a run (the samples t_0 .. t_{n-1} enter the metrics),
    rounded in the simulation's dtype exactly as :func:`jaxsim.model.metrics.horizon` does."""
    d = np.dtype(dtype)
    ratio = np.asarray(duration, d) / np.asarray(dt, d)
    return np.maximum(np.rint(ratio).astype(np.int64), 1)


def delay_slots(max_delay: float, min_dt: float) -> int:
    """Delay-line capacity: the longest delay in steps plus the interpolation and w' taps,
    rounded up to a power of two so that the ring index is a bit mask."""
    need = int(math.ceil(max_delay / min_dt)) + 4
    return 1 << (need - 1).bit_length()


def static_for(p: Mapping[str, Any], components: tuple[str, ...] = ()) -> Static:
    """The static configuration of a run or block from resolved parameters; array values
    are a sweep's axes (a full product grid), so the extremes of each decide. ``components``:
    the modules (a study's ``components``) that whoever traces the block imports first."""
    dt = float(np.min(np.asarray(p["dt"], float)))
    duration = float(np.max(np.asarray(p["duration"], float)))
    jitter = float(np.max(np.asarray(p.get("tau_jitter", 0.0), float)))
    frame_age = p.get("frame_age", "compensated")
    rates = np.asarray(p.get("frame_rate", 0.0), float)
    # a compensated frame is read up to one frame period (plus a step) further back
    age = (1.0 / float(np.min(rates[rates > 0])) + dt
           if frame_age == "compensated" and (rates > 0).any() else 0.0)
    longest = max(float(np.max(np.asarray(p["tau"], float))) + jitter,
                  float(np.max(np.asarray(p["tau_max"], float)))) + age
    window = (delay_slots(longest + float(np.max(np.asarray(p["increment_window"], float))), dt)
              if registry.components("estimator").entry(p["w_source"]).meta.get("window_lines")
              else 0)
    return Static(
        trajectory=p["trajectory"], w_source=p["w_source"], dtype=p["dtype"],
        n_steps=int(n_steps(duration, dt, p["dtype"])),
        slots=delay_slots(longest, dt), window_slots=window,
        framed=bool(np.max(np.asarray(p.get("frame_rate", 0.0), float)) > 0),
        jittered=jitter > 0,
        saturated=bool(np.isfinite(np.asarray(p.get("v_max", math.inf), float)).any()
                       or np.isfinite(np.asarray(p.get("w_max", math.inf), float)).any()),
        noise_held=bool(np.max(np.asarray(p.get("noise_rate", 0.0), float)) > 0),
        sign_step=p.get("sign_step", "implicit"),
        dw_scheme=p.get("dw_scheme", "central"),
        frame_age=frame_age,
        integrator=p.get("integrator", "euler"),
        controller=p.get("controller", "flatness"),
        noise=p.get("noise_model", "clipped_normal"),
        components=tuple(components),
    )


def markdown_table() -> str:
    """The parameter table of the docs, generated from SPECS so the two cannot drift apart."""
    cell = lambda text: str(text).replace("|", "\\|")  # noqa: E731  (a pipe ends a cell)
    rows = ["| name | unit | default | allowed | meaning |", "|---|---|---|---|---|"]
    for k, s in SPECS.items():
        default = derived_default(k) if k in DERIVED else (
            f"{s.default:.6g}" if isinstance(s.default, float) else str(s.default))
        rows.append(f"| `{k}` | {cell(s.unit)} | {cell(default)} | {cell(s.allowed())} | "
                    f"{cell(s.doc)} |")
    rows.append("| `L` | 1/s | — | as L1 | sets L1, L2 and L3 at once |")
    return "\n".join(rows)


PARAMETERS_PAGE_HEADER = """# Parameters

One flat namespace serves study files (`[params]`, `[grid]`), `--set KEY=VALUE` and the
attributes of every result file. SI units, radians inside, degrees only where the name says
so. `L` is an alias that sets L1, L2 and L3 at once. A parameter whose default names another
(`hold_until`: `tau_max`) follows that parameter unless it is given; `G`'s default is looked
up by the estimator form `w_source`. The choices of `controller`, `w_source`, `trajectory`,
`noise_model` and `integrator` are the names in their component tables; a module that
registers components of its own adds its names and its parameters (`jaxsim params
--components MODULE` lists them; docs/api.md, "Components").

This page is generated from `jaxsim/model/params.py`; `tests/test_docs.py` fails when it is
stale. Regenerate it with

    python -c "from jaxsim.model.params import parameters_page; print(parameters_page(), end='')" > docs/parameters.md
"""


registry.listen(_component_registered)


def parameters_page() -> str:
    """docs/parameters.md: a header and :func:`markdown_table`."""
    return PARAMETERS_PAGE_HEADER + "\n" + markdown_table() + "\n"
