"""The closed loop: plant, delayed noisy measurement, delay estimator, predictor observer and
controller composed into one pure step, shaped for ``lax.scan``.

The step is written once for a *block* of B trials: per-trial quantities are [B] arrays,
delay lines are [slots, 3, B] (pose, estimate) and [slots, B] (w) with one shared write head,
and every parameter leaf is either a scalar (shared by the block, computed once per step) or a
[B] array (swept). A single run is a block of LANES trials. This explicit batching is the one
place where trials are vectorised; it replaces ``vmap``, which would turn the ring-buffer
writes into per-trial scatters (2.6–5× slower, measured).

Order of one step at t_k = k·dt (forward Euler throughout):
  1. the plant pose q_k enters its line; z_k = q(t_k − τ) + n(t_k) (held between frames) (7)
  2. the estimate q̂_k enters its line; the controller gives v', w_k from q̂_k, v_k      (19)
  3. w_{k−1} enters the w line, w_k stands in for sample k; σ and w'(t_k − τ̂) update τ̂
                                                                                  (8), (10)
  4. q̂_{k+1} from (16) with q̂(t_k − τ̂_k);  q_{k+1} from (2);  v_{k+1} = v_k + dt·v'
  5. the metrics fold in sample k (the carried state only: see the note in `step`)
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
from jax import lax

from . import bounded_noise, delay_line, metrics, noise, paths
from .controller import flatness_controller
from .delay_estimator import (EstimatorState, implicit_sliding_mode_rate, sliding_mode_rate,
                              super_twisting, update_tau_hat)
from .observer import predictor_observer
from .params import Params, Static
from .plant import Pose, euler, unicycle
from .trig import sincos


# Blocks are padded to a multiple of LANES trials. XLA vectorises the trial axis, and its
# scalar remainder loops contract multiply-adds differently from the vector body, so a trial
# computed in a remainder lane differs in the last bit; with every block a multiple of 16 every
# trial takes the vector path and the results do not depend on the block size (tested).
LANES = 16


def padded(n: int) -> int:
    """The block size actually compiled for n trials: a multiple of LANES."""
    return max(LANES, -(-int(n) // LANES) * LANES)


class Lines(NamedTuple):
    """Delay lines: the plant pose (for z), the observer's estimate, and w."""

    q: jnp.ndarray  # [slots, 3, B]: x, y, θ in one line
    qh: jnp.ndarray  # [slots, 3, B]: x̂, ŷ, θ̂ (one row write and two reads a step; separate
    w: jnp.ndarray   # lines per channel made XLA copy a whole line every step: measured)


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


class Observation(NamedTuple):
    """What one step saw and did, for recorded runs (``jaxsim simulate``)."""

    ref: paths.Flat
    z: Pose
    w: jnp.ndarray


def cast(p: Params, dtype) -> Params:
    return Params(*(jnp.asarray(leaf, dtype) for leaf in p))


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
    n0 = _noise(keys, 0, p, dtype, static.noise_held, table, static.n_steps)
    qh = Pose(q.x + n0.x + p.eh0_x, q.y + n0.y + p.eh0_y,
              q.theta + n0.theta + jnp.deg2rad(p.eh0_theta_deg))
    slots = static.slots
    lines = Lines(delay_line.filled(slots, jnp.stack(q)),
                  delay_line.filled(slots, jnp.stack(qh)),
                  delay_line.filled(slots, full(0)))  # w = 0 before t = 0
    tau_hat = full(jnp.where(p.tau_known != 0, p.tau, p.tau_hat0))
    est = EstimatorState(tau_hat, full(0), full(q.theta + n0.theta), full(0))  # d0 = z_θ(0)
    v0 = full(paths.speed(ref))
    if static.saturated:
        v0 = jnp.clip(v0, -p.v_max, p.v_max)
    return State(jnp.zeros((), jnp.int32), q, qh, v0, full(0), full(-1), Pose(*qh),
                 jnp.zeros(shape, jnp.int32), full(0),
                 est, lines, jnp.ones(shape, bool), metrics.init(shape, tau_hat, dtype))


def _per_channel(whole):
    """A delay in whole steps, scalar or [B], shaped to index a [slots, 3, B] line."""
    return whole if jnp.ndim(whole) == 0 else whole[None]


def _noise(keys, k, p: Params, dtype, held: bool, table=None, n_steps=None) -> Pose:
    """n at step k: sample k, or the held sample of the noise period at t_k (noise_rate);
    with a ``table``, a search's bounded noise instead (:mod:`.bounded_noise`)."""
    if table is not None:
        return Pose(*bounded_noise.sample(table, k, n_steps, p.noise_bound))
    t = dtype.type
    i = noise.sample_index(k, p.dt, p.noise_rate) if held else k
    return Pose(*(noise.clipped_normal(keys, i, c, p.noise_std, p.noise_bound, t)
                  for c in range(noise.CHANNELS)))


def step(static: Static, p: Params, keys, s: State, table=None) -> tuple[State, Observation]:
    """One closed-loop step of a block. Pure; never raises; diverged trials stay frozen."""
    dtype = jnp.dtype(static.dtype)
    k, dt = s.k, p.dt
    t = k * dt
    ref = paths.reference(static.trajectory, p, t)

    # 1. delayed, noisy measurement (7)
    lq = delay_line.write(s.lines.q, k, jnp.stack(s.q))
    n = _noise(keys, k, p, dtype, static.noise_held, table, static.n_steps)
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
        zq = delay_line.read(lq, k, _per_channel(tau_whole), tau_frac)
        z = Pose(*(jnp.where(new_frame, zq[c] + n[c], s.z_held[c]) for c in range(3)))
        age = jnp.where(new_frame, 0, s.age + 1)
    else:
        frame, new_frame, age = s.frame, True, s.age
        tau_whole, tau_frac = delay_line.split_delay(p.tau / dt)
        zq = delay_line.read(lq, k, _per_channel(tau_whole), tau_frac)
        z = Pose(*(zq[c] + n[c] for c in range(3)))

    # 2. controller on the estimated pose (19)
    lqh = delay_line.write(s.lines.qh, k, jnp.stack(s.qh))
    sin_h, cos_h = sincos(s.qh.theta)
    dv, w = flatness_controller(ref, s.qh.x, s.qh.y, s.v, cos_h, sin_h, p.k1, p.k2, p.v_min)
    if static.saturated:  # what the wheels really apply
        w = jnp.clip(w, -p.w_max, p.w_max)

    # 3. delay estimator (8), (10); w(t − τ̂) and w'(t − τ̂) from the controller's w history
    # The w line lags one step: it receives w_{k-1} (carried) first, then is read, with the
    # fresh w_k standing in for sample k. Writing the carried value before any read is what
    # lets XLA update the line in place (writing w_k after its reads made it copy the whole
    # line every step: measured).
    lw = delay_line.write(s.lines.w, k - 1, s.w_prev)
    est = s.est
    hat_whole, hat_frac = delay_line.split_delay(est.tau_hat / dt)
    if (static.framed or static.jittered) and static.frame_age == "compensated":
        # a held frame was captured `age` steps before the current one would have been: the
        # estimator and the observer compare it with their history at that capture time, so
        # the delay they estimate is τ itself, not τ plus the frame's age
        hat_whole = hat_whole + age
    w_a = delay_line.tap(lw, k, hat_whole, w)
    w_b = delay_line.read_at(lw, k - hat_whole - 1)
    w_c = delay_line.read_at(lw, k - hat_whole - 2)
    w_hat = w_a + hat_frac * (w_b - w_a)  # w(t − τ̂)
    w_before = w_b + hat_frac * (w_c - w_b)  # w(t − τ̂ − dt)
    if static.dw_scheme == "central":  # w'(t − τ̂) over [t − τ̂ − dt, t − τ̂ + dt]
        # the backward difference shares w(t − τ̂) with σ: noise in that sample then moves σ
        # and w' together and biases τ̂' upwards (docs/estimator.md). Within a step of the
        # present there is no later sample: the backward difference is used there.
        w_up = delay_line.tap(lw, k, jnp.maximum(hat_whole - 1, 0), w)
        w_after = w_up + hat_frac * (w_a - w_up)  # w(t − τ̂ + dt)
        dw = jnp.where(hat_whole > 0, (w_after - w_before) / (2 * dt), (w_hat - w_before) / dt)
    else:
        dw = (w_hat - w_before) / dt  # w'(t − τ̂), one-step backward difference
    alpha = jnp.where(p.dw_filter > 0, dt / (p.dw_filter + dt), 1)
    dw_f = est.dw_f + alpha * (dw - est.dw_f)
    if static.w_source == "oracle":
        w_m = delay_line.read_before_write(lw, k, tau_whole, tau_frac, w)  # the true w(t − τ)
        w_m = jnp.where(new_frame, w_m, s.w_m_held)  # seen at frames only
        d0, d1 = est.d0, est.d1
    else:  # Remark 3: differentiate the noisy delayed heading
        d0, d1 = super_twisting(est.d0, est.d1, z.theta, p.diff_lipschitz, dt)
        w_m = d1  # the estimate of z_θ' = w(t − τ) that includes z_θ(t_k)
    if static.sign_step == "implicit":  # chattering-free (Acary & Brogliato)
        rate = implicit_sliding_mode_rate(w_m, w_hat, dw_f, p.G, dt)
    else:  # (10) stepped literally
        rate = sliding_mode_rate(w_m, w_hat, dw_f, p.G)
    tau_hat = update_tau_hat(est.tau_hat, rate, dw_f, t, p)

    # 4. predictor observer (16), plant (2), compensator
    qh_delayed = Pose(*delay_line.read(lqh, k, _per_channel(hat_whole), hat_frac))
    dqh = predictor_observer(s.v, w, cos_h, sin_h, z, qh_delayed, p.L1, p.L2, p.L3)
    qh = euler(s.qh, dqh, dt)
    q = euler(s.q, unicycle(s.q, s.v, w), dt)
    v = s.v + dt * dv
    if static.saturated:  # the compensator state is what is applied
        v = jnp.clip(v, -p.v_max, p.v_max)

    # Metrics and divergence look at sample k only, i.e. at the carried state: nothing here
    # may depend on the *new* state, or XLA's CPU fusion recomputes the whole step inside
    # every state update that depends on it (measured 7–10× slower). A trial whose state
    # stops being finite is therefore caught one step later, at sample k + 1; from then on its
    # metrics are frozen, and whatever its own state does stays in its own lanes.
    n_k, rms_from = metrics.horizon(p)
    pos_error = jnp.hypot(s.q.x - ref.x, s.q.y - ref.y)
    heading_error = metrics.wrap_angle(s.q.theta - paths.heading(ref))
    finite = jnp.isfinite(s.q.x + s.q.y + s.q.theta + s.qh.x + s.qh.y + s.qh.theta + s.v
                          + est.tau_hat + est.d1 + w)
    in_run = s.alive & (k < n_k)
    too_far = pos_error > p.diverge_pos
    dies = in_run & (too_far | ~finite)
    live = in_run & finite
    est_error_sq = ((s.qh.x - s.q.x) ** 2 + (s.qh.y - s.q.y) ** 2
                    + (s.qh.theta - s.q.theta) ** 2)  # ‖q̂_k − q_k‖², for growth_rate
    acc = metrics.update(s.acc, k, live, pos_error, heading_error,
                         jnp.abs(est.tau_hat - p.tau), s.v, w, rms_from, p, est_error_sq, n_k,
                         jnp.hypot(s.qh.x - s.q.x, s.qh.y - s.q.y),
                         metrics.wrap_angle(s.qh.theta - s.q.theta))
    acc = acc._replace(div_step=jnp.where(dies, k, acc.div_step),
                       final_tau_hat=jnp.where(in_run & ~dies, tau_hat, acc.final_tau_hat))
    new = State(
        k=k + 1, q=q, qh=qh, v=v, w_prev=w, frame=frame, z_held=z, age=age,
        w_m_held=w_m if static.w_source == "oracle" else s.w_m_held,
        est=EstimatorState(tau_hat, dw_f, d0, d1),
        lines=Lines(lq, lqh, lw), alive=s.alive & ~dies, acc=acc,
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
