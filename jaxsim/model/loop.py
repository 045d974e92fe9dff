"""The closed loop: plant, delayed noisy measurement, delay estimator, predictor observer and
controller composed into one pure step, shaped for ``lax.scan``.

The step is written once for a *block* of B trials: per-trial quantities are [B] arrays,
delay lines are [slots, 3, B] (pose, estimate) and [slots, B] (w) with one shared write head,
and every parameter leaf is either a scalar (shared by the block, computed once per step) or a
[B] array (swept). A single run is a block of LANES trials. This explicit batching is the one
place where trials are vectorised; it replaces ``vmap``, which would turn the ring-buffer
writes into per-trial scatters (2.6–5× slower, measured).

Order of one step at t_k = k·dt (``integrator = "euler"``, forward Euler):
  1. the plant pose q_k enters its line; z_k = q(t_k − τ) + n(t_k) (held between frames) (7)
  2. the estimate q̂_k enters its line; the controller gives v', w_k from q̂_k, v_k      (19)
  3. w_{k−1} enters the w line, w_k stands in for sample k; σ and w'(t_k − τ̂) update τ̂
                                                                                  (8), (10)
  4. q̂_{k+1} from (16) with q̂(t_k − τ̂_k);  q_{k+1} from (2);  v_{k+1} = v_k + dt·v'
  5. the metrics fold in sample k (the carried state only: see the note in `step`)
Steps 2–4 are one function, :func:`rhs`, the right-hand side of the whole loop. With
``integrator = "heun"`` (explicit trapezoidal rule, second order) step 4 is the prediction:
:func:`rhs` is evaluated again at t_{k+1} on it, reading the delay lines at t_{k+1}
(:class:`History`), and the state advances by dt times the mean of the two rates.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax.numpy as jnp
from jax import lax

from . import bounded_noise, delay_line, metrics, noise, paths, registry
from .lanes import LANES, padded  # noqa: F401 (a block's width, importable without JAX)
from . import delay_estimator as de
from .delay_estimator import EstimatorState, implicit_sliding_mode_rate, sliding_mode_rate
from .estimator_forms import FormInputs
from .integrators import Stage
from .observer import predictor_observer
from .params import Params, Static
from .plant import Pose, unicycle
from .trig import sincos


def _form(static: Static):
    """The estimator form of ``static.w_source`` (the estimator registry)."""
    return registry.components("estimator")[static.w_source]


class Lines(NamedTuple):
    """Delay lines: the plant pose (for z), the observer's estimate, and w; the window forms
    of the estimator add theirs (None where unused)."""

    q: jnp.ndarray  # [slots, 3, B]: x, y, θ in one line
    qh: jnp.ndarray  # [slots, 3, B]: x̂, ŷ, θ̂ (one row write and two reads a step; separate
    w: jnp.ndarray   # lines per channel made XLA copy a whole line every step: measured)
    z_win: Any = None  # increments: [window_slots, 2, B], z_θ and its frame's age (steps)
    theta_int: Any = None  # increments: [window_slots, B], Θ = ∫ w
    washed: Any = None  # washout: [slots, B], Θ through the washout


class State(NamedTuple):
    k: jnp.ndarray  # step counter (scalar int32): the shared write head
    q: Pose  # true pose
    qh: Pose  # estimated pose
    v: jnp.ndarray  # compensator state: the linear velocity
    w_prev: jnp.ndarray  # w of the previous step, not yet in the w line
    frame: jnp.ndarray  # index of the last camera frame (frame_rate > 0 or jitter only)
    z_held: Pose  # the measurement of that frame, held until the next
    age: jnp.ndarray  # steps since that frame arrived (int32)
    w_m_held: jnp.ndarray  # the oracle's w(t − τ) of that frame
    est: EstimatorState
    lines: Lines
    alive: jnp.ndarray  # not diverged (the metrics of a diverged trial stay frozen)
    acc: metrics.Accumulator
    # The reads at the true delay τ, which is the same at every step: their older tap at
    # t_k, sample k − n − 1 (n = τ's whole steps), is the newer one of step k − 1, carried
    # here, so that each line is gathered once a step at τ, not twice (None: not read so)
    z_tau: Any = None  # sample k − n − 1 of the pose line, [3, B] (None with jitter)
    w_tau: Any = None  # sample k − n − 1 of the w line (forms that read w at τ only)


class Observation(NamedTuple):
    """What one step saw and did, for recorded runs (``jaxsim simulate``)."""

    ref: paths.Flat
    z: Pose
    w: jnp.ndarray


def cast(p: Params, dtype) -> Params:
    return Params(*(jnp.asarray(leaf, dtype) for leaf in p[:-1]),
                  extra={k: jnp.asarray(v, dtype) for k, v in p.extra.items()})


def init(static: Static, p: Params, keys, table=None) -> State:
    """Initial state of a block (the robot at rest before t = 0, q̂(0) = z(0) + ê); ``keys`` are the trials' noise keys, shape [B]; ``table``, when given, the adversarial noise (:mod:`.bounded_noise`)."""
    dtype = jnp.dtype(static.dtype)
    shape = jnp.shape(keys)
    ref = paths.reference(static.trajectory, p, jnp.zeros((), dtype))
    theta_r = paths.heading(ref)
    full = lambda a: jnp.broadcast_to(jnp.asarray(a, dtype), shape)  # noqa: E731
    q = Pose(full(ref.x + p.e0_x), full(ref.y + p.e0_y),
             full(theta_r + jnp.deg2rad(p.e0_theta_deg)))
    # z(0) = q(−τ) + n_0 = q(0) + n_0 (constant history); q̂(0) = z(0) + ê
    n0 = _noise(keys, 0, p, dtype, static.noise_held, table, static.n_steps, static.noise)
    qh = Pose(q.x + n0.x + p.eh0_x, q.y + n0.y + p.eh0_y,
              q.theta + n0.theta + jnp.deg2rad(p.eh0_theta_deg))
    slots = static.slots
    z_theta0 = q.theta + n0.theta
    form = _form(static)
    lines = Lines(delay_line.filled(slots, jnp.stack(q)),
                  delay_line.filled(slots, jnp.stack(qh)),
                  delay_line.filled(slots, full(0)),  # w = 0 before t = 0
                  *form.init_lines(slots, static.window_slots, full, z_theta0))
    tau_hat = full(jnp.where(p.tau_known != 0, p.tau, p.tau_hat0))
    est = EstimatorState(tau_hat, full(0), jnp.zeros(shape, bool),
                         form.init_states(z_theta0, full))
    v0 = full(paths.speed(ref))
    if static.saturated:
        v0 = jnp.clip(v0, -p.v_max, p.v_max)
    return State(jnp.zeros((), jnp.int32), q, qh, v0, full(0), full(-1), Pose(*qh),
                 jnp.zeros(shape, jnp.int32), full(0),
                 est, lines, jnp.ones(shape, bool), metrics.init(shape, tau_hat, dtype),
                 # samples before t = 0: the constant history
                 None if static.jittered else jnp.stack(q),
                 full(0) if form.reads_w_at_tau and not static.jittered else None)


def _per_channel(whole):
    """A delay in whole steps, scalar or [B], shaped to index a [slots, 3, B] line."""
    return whole if jnp.ndim(whole) == 0 else whole[None]


def _noise(keys, k, p: Params, dtype, held: bool, table=None, n_steps=None,
           model: str = "clipped_normal") -> Pose:
    """n at step k: sample k, or the held sample of the noise period at t_k (noise_rate),
    of the noise component ``model`` (the noise registry); with a ``table``, a search's
    bounded noise instead (:mod:`.bounded_noise`)."""
    if table is not None:
        return Pose(*bounded_noise.sample(table, k, n_steps, p.noise_bound))
    t = dtype.type
    i = noise.sample_index(k, p.dt, p.noise_rate) if held else k
    sample = registry.components("noise")[model]
    return Pose(*(sample(keys, i, c, p.noise_std, p.noise_bound, t)
                  for c in range(noise.CHANNELS)))


class History(NamedTuple):
    """The delay lines as one evaluation of the right-hand side sees them.

    At t_k (``ahead`` False) the pose and estimate lines hold samples up to k and the w line
    up to k − 1, the fresh w_k standing in for sample k (see `step`). At t_{k+1} (``ahead``
    True: Heun's second stage) the predicted pose and estimate (``q_next``, ``qh_next``)
    stand in for sample k + 1 of their lines, and the first stage's w_k and the predicted
    w_{k+1} for samples k and k + 1 of the w line: a read at t_{k+1} − d whose taps reach
    past the stored samples takes them from these, exactly as :func:`delay_line.tap` does
    at t_k.

    The reads at τ̂ are per-trial gathers, the largest cost of a step. At t_{k+1} they are
    one step later than the first stage's (``first``): while τ̂'s whole part moved by 0 or
    +1 step between the stages in every trial of the block, all but the newest sample are
    the first stage's, and one gather per line replaces three (w) and two (q̂) (the central
    w' reads a fourth w sample, one step later: its first-stage value is the newest sample
    the second stage needs, so the w line still costs one gather); otherwise (``lax.cond`` on
    the block) every tap is gathered. Both branches read the same samples, so the numbers do
    not depend on which one ran."""

    lines: Lines
    k: jnp.ndarray
    ahead: bool = False  # static: which of the two readings
    q_next: Any = None  # [3, B]: predicted sample k + 1 of the pose line
    qh_next: Any = None  # [3, B]: predicted sample k + 1 of the estimate line
    w_k: Any = None  # sample k of the w line (the first stage's w)
    first: Any = None  # HatTaps of the first stage
    w_tau: Any = None  # at t_k: sample k − n − 1 of the w line, n = τ's whole steps (State)

    def pose(self, whole, frac):
        """q(t − d), d = (whole + frac)·dt: what the camera sees."""
        if self.ahead:
            return delay_line.read_before_write(self.lines.q, self.k + 1, whole, frac,
                                                self.q_next)
        return delay_line.read(self.lines.q, self.k, whole, frac)

    def w_taps(self, whole, w_now):
        """Samples n − whole, n − whole − 1, n − whole − 2 of the w line, n the current
        sample (k, or k + 1 ahead), ``w_now`` the current w."""
        lw, k = self.lines.w, self.k
        if self.ahead:
            a = jnp.where(whole == 0, w_now, delay_line.tap(lw, k, whole - 1, self.w_k))
            b = delay_line.tap(lw, k, whole, self.w_k)
            c = delay_line.read_at(lw, k - whole - 1)
            return a, b, c
        return (delay_line.tap(lw, k, whole, w_now), delay_line.read_at(lw, k - whole - 1),
                delay_line.read_at(lw, k - whole - 2))

    def w_at_tau(self, whole, w_now):
        """Samples n − whole and n − whole − 1 of the w line, ``whole`` τ's whole steps (the
        oracle's w(t − τ)): at t_k the older one is the carried ``w_tau``."""
        if self.ahead or self.w_tau is None:
            return self.w_taps(whole, w_now)[:2]
        return delay_line.tap(self.lines.w, self.k, whole, w_now), self.w_tau

    def w_up(self, whole, w_now):
        """Sample n − max(whole − 1, 0) of the w line: the later end of the central w'."""
        lw, k, j = self.lines.w, self.k, jnp.maximum(whole - 1, 0)
        if self.ahead:
            return jnp.where(j == 0, w_now, delay_line.tap(lw, k, j - 1, self.w_k))
        return delay_line.tap(lw, k, j, w_now)

    def estimate_taps(self, whole):
        """Samples n − whole and n − whole − 1 of the estimate line ([3, B] each)."""
        lqh, k, w = self.lines.qh, self.k, _per_channel(whole)
        if self.ahead:
            return (delay_line.tap(lqh, k + 1, w, self.qh_next),
                    delay_line.read_at(lqh, k - w))
        return delay_line.read_at(lqh, k - w), delay_line.read_at(lqh, k - w - 1)

    def hat_taps(self, whole, w_now, central: bool) -> "HatTaps":
        """The taps at τ̂ (``whole`` steps, per trial) of the estimate and w lines; with
        ``central`` also :meth:`w_up`."""
        def gather(_):
            up = self.w_up(whole, w_now) if central else None
            return self.estimate_taps(whole), self.w_taps(whole, w_now), up

        if not self.ahead or self.first is None:
            return HatTaps(whole, *gather(None))
        f = self.first
        lqh, lw, k, w1 = self.lines.qh, self.lines.w, self.k, f.whole

        def reuse(_):  # whole ∈ {w1, w1 + 1}: one new sample, k + 1 − w1, per line
            same, same3 = whole == w1, _per_channel(whole == w1)
            qh_new = delay_line.tap(lqh, k + 1, _per_channel(w1), self.qh_next)
            qa, qb = f.qh
            wa, wb, wc = f.w
            if central:  # the first stage's w_up is sample k + 1 − w1 (w1 ≥ 1)
                w_new = jnp.where(w1 == 0, w_now, f.w_up)
                up = jnp.where(same, self.w_up(whole, w_now), w_new)
            else:
                w_new = jnp.where(w1 == 0, w_now, delay_line.tap(lw, k, w1 - 1, self.w_k))
                up = None
            return ((jnp.where(same3, qh_new, qa), jnp.where(same3, qa, qb)),
                    (jnp.where(same, w_new, wa), jnp.where(same, wa, wb),
                     jnp.where(same, wb, wc)), up)

        fits = jnp.all((whole == w1) | (whole == w1 + 1))
        return HatTaps(whole, *lax.cond(fits, reuse, gather, None))


class HatTaps(NamedTuple):
    """The samples an evaluation read at τ̂: the estimate line's two and the w line's three
    (four with the central w')."""

    whole: jnp.ndarray  # τ̂'s whole part (plus a held frame's age), steps
    qh: tuple  # samples n − whole, n − whole − 1 of q̂ ([3, B] each)
    w: tuple  # samples n − whole, n − whole − 1, n − whole − 2 of w
    w_up: Any = None  # sample n − max(whole − 1, 0) of w (central w' only)


class Rates(NamedTuple):
    """The closed loop's right-hand side at one time: what the integrator advances."""

    q: Pose  # plant (2)
    qh: Pose  # predictor observer (16)
    v: jnp.ndarray  # compensator v' (19)
    tau_hat: Any  # τ̂' of (10), before the holds and the projection (None: see `rhs`)
    x: tuple  # rates of the estimator form's own states (EstimatorState.x)


class Seen(NamedTuple):
    """What an evaluation of the right-hand side computed besides the rates."""

    w: jnp.ndarray  # the controller's w (saturated where w_max is finite)
    w_m: Any  # w_m(t − τ) of (8) (None for the window forms)
    dw: Any  # ∂σ/∂τ̂ (w'(t − τ̂) for the rate forms), unfiltered
    dw_f: Any  # the same after the optional low-pass
    cos_h: jnp.ndarray
    sin_h: jnp.ndarray
    taps: HatTaps  # what was read at τ̂


class At(NamedTuple):
    """Where the right-hand side is evaluated: the time, the state there, what is measured
    and the delay lines as seen from there."""

    t: Any
    ref: paths.Flat  # the reference at t
    q: Pose  # the state: pose, estimate, v, the estimator's state
    qh: Pose
    v: Any
    est: EstimatorState
    z: Pose  # z(t), read by the caller (noise and frames are held over a step)
    tau_split: Any  # the measurement's delay (whole steps, fraction): the oracle reads w(t − τ)
    # (new_frame, held w_m) where the oracle's w_m is seen at frames only (None: read at
    # every evaluation)
    w_m_hold: Any
    # how many steps before t the held frame z was captured, where the estimator and the
    # observer compare it with their history at that capture time (None: with the live
    # history, ``frame_age = "ignored"`` or no frames)
    age: Any
    h: History  # the delay lines


def rhs(static: Static, p: Params, at: At) -> tuple[Rates, Seen]:
    """The right-hand side of the closed loop at ``at`` (the integrators call it once per
    step, or twice)."""
    t, ref, q, qh, v, est, z, tau_split, w_m_hold, age, h = at
    dt = p.dt
    # controller on the estimated pose (19)
    sin_h, cos_h = sincos(qh.theta)
    dv, w = registry.components("controller")[static.controller](ref, qh, v, cos_h, sin_h, p)
    if static.saturated:  # what the wheels really apply
        w = jnp.clip(w, -p.w_max, p.w_max)

    # delay estimator (8), (10); w(t − τ̂) and w'(t − τ̂) from the controller's w history
    hat_whole, hat_frac = delay_line.split_delay(est.tau_hat / dt)
    if age is not None:
        # a held frame was captured `age` steps before t: the estimator and the observer
        # compare it with their history at that capture time, so the delay they estimate is
        # τ itself, not τ plus the frame's age
        hat_whole = hat_whole + age
    central = static.dw_scheme == "central"
    taps = h.hat_taps(hat_whole, w, central)
    w_a, w_b, w_c = taps.w
    w_hat = w_a + hat_frac * (w_b - w_a)  # w(t − τ̂)
    w_before = w_b + hat_frac * (w_c - w_b)  # w(t − τ̂ − dt)
    if central:  # w'(t − τ̂) over [t − τ̂ − dt, t − τ̂ + dt]
        # the backward difference shares w(t − τ̂) with σ: noise in that sample then moves σ
        # and w' together and biases τ̂' upwards (docs/estimator.md). Within a step of the
        # present there is no later sample: the backward difference is used there.
        w_after = taps.w_up + hat_frac * (w_a - taps.w_up)  # w(t − τ̂ + dt)
        dw = jnp.where(hat_whole > 0, (w_after - w_before) / (2 * dt), (w_hat - w_before) / dt)
    else:
        dw = (w_hat - w_before) / dt  # w'(t − τ̂), one-step backward difference
    # the estimator form (the estimator registry): w_m(t − τ), or σ and its slope itself
    w_m, sigma, dw, dx = _form(static).evaluate(FormInputs(
        static, p, h, est, z, w, tau_split, w_m_hold, age, hat_whole, hat_frac, dw))
    if w_m is not None:
        sigma = w_m - w_hat  # (8)
    if sigma is None:
        # the window forms evaluate σ once a step, at t_k: Heun's second stage reuses the
        # first stage's τ̂' (τ̂ is stepped by Euler's rule; the states in dx are not)
        rate = dw = dw_f = None
    else:
        alpha = jnp.where(p.dw_filter > 0, dt / (p.dw_filter + dt), 1)
        dw_f = est.dw_f + alpha * (dw - est.dw_f)
        if static.sign_step == "implicit":  # chattering-free (Acary & Brogliato)
            rate = implicit_sliding_mode_rate(sigma, dw_f, p.G, dt)
        else:  # (10) stepped literally
            rate = sliding_mode_rate(sigma, dw_f, p.G)

    # predictor observer (16) and plant (2)
    qa, qb = taps.qh
    qh_delayed = Pose(*(qa + hat_frac * (qb - qa)))
    dqh = predictor_observer(v, w, cos_h, sin_h, z, qh_delayed, p.L1, p.L2, p.L3)
    dq = unicycle(q, v, w)
    return Rates(dq, dqh, dv, rate, dx), Seen(w, w_m, dw, dw_f, cos_h, sin_h, taps)


def _measure(static: Static, p: Params, keys, k, t, s: State, lq, dtype, table=None):
    """z_k = q(t_k − τ) + n(t_k), held between frames (7); returns (z, n(t_k), frame,
    new_frame, the frame's age in steps, the delay of this sample as (whole steps, fraction),
    the newer tap of the read, the next step's ``z_tau``)."""
    n = _noise(keys, k, p, dtype, static.noise_held, table, static.n_steps, static.noise)
    dt = p.dt
    if static.framed or static.jittered:  # beyond the paper: frames, held, with jitter
        frame = jnp.broadcast_to(jnp.where(p.frame_rate > 0, jnp.floor(t * p.frame_rate),
                                           k.astype(dtype)), s.frame.shape)
        new_frame = (k == 0) | (frame != s.frame)
        delay = p.tau
        if static.jittered:
            u = noise.uniform(noise.lowbias32(keys ^ noise.JITTER_SALT),
                              frame.astype(jnp.uint32), 0, dtype.type)
            longest = (static.slots - 3) * dt  # causal and inside the line
            delay = jnp.clip(p.tau + p.tau_jitter * (2 * u - 1), 0, longest)
        tau_whole, tau_frac = delay_line.split_delay(delay / dt)
        zq, z_tau = _read_at_tau(lq, k, tau_whole, tau_frac, s.z_tau)
        z = Pose(*(jnp.where(new_frame, zq[c] + n[c], s.z_held[c]) for c in range(3)))
        age = jnp.where(new_frame, 0, s.age + 1)
    else:
        frame, new_frame, age = s.frame, True, s.age
        tau_whole, tau_frac = delay_line.split_delay(p.tau / dt)
        zq, z_tau = _read_at_tau(lq, k, tau_whole, tau_frac, s.z_tau)
        z = Pose(*(zq[c] + n[c] for c in range(3)))
    return z, n, frame, new_frame, age, (tau_whole, tau_frac), z_tau


def _read_at_tau(lq, k, whole, frac, before):
    """q(t_k − τ) from the pose line (sample k written), and its newer tap, sample k − whole:
    the older one is ``before`` (sample k − whole − 1, carried from the step before) where τ
    is the same at every step, else (jitter: ``before`` None) read as well."""
    if before is None:
        return delay_line.read(lq, k, _per_channel(whole), frac), None
    a = delay_line.read_at(lq, k - _per_channel(whole))
    return a + frac * (before - a), a  # delay_line.read's interpolation


def ahead(static: Static, p: Params, k, lines: Lines, z: Pose, n: Pose, tau_split,
          held_z: bool, compensated: bool, age, seen: Seen, q: Pose, qh: Pose, v,
          est: EstimatorState) -> tuple[Rates, Seen]:
    """The right-hand side at t_{k+1} on a predicted state (q, q̂, v, ``est``), reading the
    delay lines at t_{k+1} (:class:`History`): Heun's second stage. z(t_{k+1}) =
    q(t_{k+1} − τ) + n(t_k) (the same noise sample), or the held frame, one step older."""
    t1 = (k + 1) * p.dt
    ref1 = paths.reference(static.trajectory, p, t1)
    h1 = History(lines, k, True, jnp.stack(q), jnp.stack(qh), seen.w, seen.taps)
    if held_z:
        z1 = z
    else:
        zq1 = h1.pose(_per_channel(tau_split[0]), tau_split[1])
        z1 = Pose(*(zq1[c] + n[c] for c in range(3)))
    hold1 = (False, seen.w_m) if held_z else None  # a frame's w_m holds over the step
    return rhs(static, p, At(t1, ref1, q, qh, v, est, z1, tau_split, hold1,
                             age + 1 if compensated else None, h1))


def step(static: Static, p: Params, keys, s: State, table=None) -> tuple[State, Observation]:
    """One closed-loop step of a block. Pure; never raises; diverged trials stay frozen.

    ``static.integrator`` picks the scheme: ``euler`` evaluates :func:`rhs` once, at t_k;
    ``heun`` (explicit trapezoidal rule) a second time at t_{k+1} on the Euler prediction,
    reading the delay lines at t_{k+1} (:class:`History`), and advances with the mean of the
    two rates. Measurement noise and held frames are constant over a step (a zero-order
    hold of their samples), so both stages see the same n(t_k); both use the same estimator
    law (``sign_step``, ``dw_scheme``), and compare a held frame with the histories at its
    capture time (``frame_age``) as the first stage does.
    """
    dtype = jnp.dtype(static.dtype)
    k, dt = s.k, p.dt
    t = k * dt
    ref = paths.reference(static.trajectory, p, t)

    # 1. delayed, noisy measurement (7)
    lq = delay_line.write(s.lines.q, k, jnp.stack(s.q))
    z, n, frame, new_frame, age, tau_split, z_tau = _measure(static, p, keys, k, t, s, lq,
                                                             dtype, table)
    held_z = static.framed or static.jittered
    compensated = held_z and static.frame_age == "compensated"

    # 2.–4. the right-hand side at t_k: controller (19), estimator (8), (10), observer (16)
    # The w line lags one step: it receives w_{k-1} (carried) first, then is read, with the
    # fresh w_k standing in for sample k. Writing the carried value before any read is what
    # lets XLA update the line in place (writing w_k after its reads made it copy the whole
    # line every step: measured).
    lqh = delay_line.write(s.lines.qh, k, jnp.stack(s.qh))
    lw = delay_line.write(s.lines.w, k - 1, s.w_prev)
    est = s.est
    form = _form(static)
    lines = form.write_lines(s.lines._replace(q=lq, qh=lqh, w=lw), k, z, est,
                             age if compensated else jnp.zeros_like(age), dtype)
    hold = (new_frame, s.w_m_held) if held_z else None
    r1, seen = rhs(static, p, At(t, ref, s.q, s.qh, s.v, est, z, tau_split, hold,
                                 age if compensated else None,
                                 History(lines, k, w_tau=s.w_tau)))
    w = seen.w
    released = de.released(est.released, t, de.transient_error(
        ref, s.qh, s.v, seen.cos_h, seen.sin_h, p.k1), p)
    # 4. the state at t_{k+1}: the integrator (the integrator registry: Euler, Heun)
    def next_stage(q1, qh1, v1, est1):
        return ahead(static, p, k, lines, z, n, tau_split, held_z, compensated, age, seen,
                     q1, qh1, v1, est1)

    q, qh, v, x, tau_hat = registry.components("integrator")[static.integrator](Stage(
        static, p, s, r1, seen, released, next_stage))

    # Metrics and divergence look at sample k only, i.e. at the carried state: nothing here
    # may depend on the *new* state, or XLA's CPU fusion recomputes the whole step inside
    # every state update that depends on it (measured 7–10× slower). A trial whose state
    # stops being finite is therefore caught one step later, at sample k + 1; from then on its
    # metrics are frozen, and whatever its own state does stays in its own lanes.
    n_k, rms_from = metrics.horizon(p)
    pos_error = jnp.hypot(s.q.x - ref.x, s.q.y - ref.y)
    heading_error = metrics.wrap_angle(s.q.theta - paths.heading(ref))
    finite = jnp.isfinite(s.q.x + s.q.y + s.q.theta + s.qh.x + s.qh.y + s.qh.theta + s.v
                          + est.tau_hat + sum(est.x) + w)
    in_run = s.alive & (k < n_k)
    too_far = pos_error > p.diverge_pos
    dies = in_run & (too_far | ~finite)
    live = in_run & finite
    est_pos_sq = (s.qh.x - s.q.x) ** 2 + (s.qh.y - s.q.y) ** 2
    est_theta_sq = (s.qh.theta - s.q.theta) ** 2
    est_error_sq = est_pos_sq + est_theta_sq  # ‖q̂_k − q_k‖², for growth_rate
    sample = metrics.Sample(
        k, live, pos_error, pos_error * pos_error, heading_error, jnp.abs(est.tau_hat - p.tau),
        s.v, w, rms_from, n_k, est_error_sq, jnp.hypot(s.qh.x - s.q.x, s.qh.y - s.q.y),
        metrics.wrap_angle(s.qh.theta - s.q.theta), (est_pos_sq, est_theta_sq))
    # The fold is a branch, skipped past every trial's horizon (where ``live``, which masks
    # every update but sample 0's, is false), so that it gets the sample as materialised
    # operands: inline, XLA recomputed the masks (live, the window weights) inside each of
    # the ~20 accumulator updates (the fold then cost twice as much, measured).
    acc = lax.cond(jnp.any(k < n_k), metrics.update, lambda acc, x, p: acc, s.acc, sample, p)
    acc = acc._replace(div_step=jnp.where(dies, k, acc.div_step),
                       final_tau_hat=jnp.where(in_run & ~dies, tau_hat, acc.final_tau_hat))
    new = State(
        k=k + 1, q=q, qh=qh, v=v, w_prev=w, frame=frame, z_held=z, age=age,
        w_m_held=seen.w_m if form.holds_w_m else s.w_m_held,
        est=EstimatorState(tau_hat, seen.dw_f, released, x),
        lines=lines, alive=s.alive & ~dies, acc=acc, z_tau=z_tau,
        # sample k − n of the w line, the newer tap of w at τ (the same read as the form's)
        w_tau=None if s.w_tau is None else delay_line.tap(lines.w, k, tau_split[0], w),
    )
    return new, Observation(ref, z, w)


def advance(static: Static, p: Params, keys, s: State, n, table=None) -> State:
    """``n`` steps from ``s``. ``n`` is traced: one compiled program serves every n, so a run
    cut into chunks of any length goes through the very same loop body as a run in one piece
    and gives the same state to the last bit (recorded runs are made this way). ``table``:
    adversarial noise [channels, segments, B] instead of the random noise (None: random)."""
    p = cast(p, static.dtype)
    table = None if table is None else jnp.asarray(table, static.dtype)
    return lax.fori_loop(0, jnp.asarray(n, jnp.int32),
                         lambda _, s: step(static, p, keys, s, table)[0], s)


def outcome(static: Static, p: Params, s: State) -> metrics.Outcome:
    """The per-trial outcome of a run that has reached state ``s``."""
    return metrics.finalize(s.acc, cast(p, static.dtype))


def start(static: Static, p: Params, keys, table=None) -> State:
    """The initial state, from uncast parameters (as :func:`advance` takes them)."""
    table = None if table is None else jnp.asarray(table, static.dtype)
    return init(static, cast(p, static.dtype), keys, table)


def run(static: Static, p: Params, keys, table=None) -> metrics.Outcome:
    """Run a block for static.n_steps steps; returns the per-trial outcome."""
    return outcome(static, p, advance(static, p, keys, start(static, p, keys, table),
                                      static.n_steps, table))


def run_checkpointed(static: Static, p: Params, keys, table=None,
                     chunk: int | None = None) -> metrics.Outcome:
    """:func:`run` shaped for reverse-mode differentiation: the scan runs in chunks of
    ``chunk`` steps (default ≈ √n), each under ``jax.checkpoint``, so the backward pass keeps
    one state per chunk and recomputes a chunk's steps, instead of keeping every step's.
    Memory is O((n/chunk + chunk) · state) rather than O(n · state). The steps after the
    horizon (padding to whole chunks) leave the metrics unchanged."""
    import jax

    p = cast(p, static.dtype)
    table = None if table is None else jnp.asarray(table, static.dtype)
    n = static.n_steps
    chunk = chunk or max(1, int(round(n ** 0.5)))
    n_chunks = -(-n // chunk)
    s0 = init(static, p, keys, table)

    def body(s, _):
        return step(static, p, keys, s, table)[0], None

    @jax.checkpoint
    def run_chunk(s, _):
        return lax.scan(body, s, None, length=chunk)[0], None

    s, _ = lax.scan(run_chunk, s0, None, length=n_chunks)
    return metrics.finalize(s.acc, p)
