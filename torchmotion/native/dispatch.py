"""When the predictor's step runs the native kernels, and the glue between its tensors and them: the one place that
decides (:func:`native_applies`, :func:`native_step`).

The native step runs when every one of these holds, else the torch step runs (the reference):

* numba is installed (``pip install torchmotion[fast]``) and ``settings.native_step`` is on (the environment's
  ``TORCHMOTION_NATIVE=0`` or ``with settings.native_step(False):`` turn it off);
* no autograd (``torch.no_grad`` or ``torch.inference_mode``), not tracing or compiling;
* CPU samples (B, D) of the predictor's dtype, float32 or float64, at most :data:`MAX_STREAMS` streams (other
  samples take the torch step, which checks and converts them);
* the predictor's stages are those the kernels implement: ``phase="belief"`` with ``belief_intent_points=0`` (the
  default);
* at this sample every stream is inside a motion and every sample is valid (finite, within ``sample_limit``); and
  the conditioning's innovation covariance is positive definite without jitter (the kernel says so; else the torch
  step runs this sample).

Idle samples run natively too (the ring buffer and the onset rows, :mod:`torchmotion.native.onset`: bit for bit the
torch rows, as onset decisions need) where every stream is idle, no onset check is due at this sample (9 samples of
10), the rule is the default fused staggered DTW and the streams have at most two joints. The onset checks, the
detection and the sample that starts a motion take the torch step: the state is the same either way, so the two
alternate freely. Inside that torch step, the belief a detection starts (the evidence of
the ~110 samples before it, ``MotionPredictor._initial_belief``) takes :func:`native_prefix_belief` under the same
conditions (a few streams detected at once): it is most of a detection step's time (35 ms of torch on one stream).
"""

from __future__ import annotations

import weakref

import numpy as np
import torch

from torchmotion import settings
from torchmotion.native._jit import NUMBA_VERSION

__all__ = ["MAX_STREAMS", "available", "native_applies", "native_step", "native_prefix_belief"]

#: the most streams a native step takes: the few streams of one controller. The kernels loop over them: every stream
#: in a motion, float64, 1 / 2 / 4 / 8 streams took 0.111 / 0.158 / 0.241 / 0.403 ms against the torch step's
#: 1.18 / 1.82 / 2.94 / 4.18 ms (0.08-0.10x). A batch runs natively only where all its streams are in a motion or
#: all idle, which larger batches seldom are; they stay with the torch step's batched ops (and its GPU path)
MAX_STREAMS = 8

_DTYPES = (torch.float32, torch.float64)

#: per predictor: its constants as numpy views ("constants", "onset") and the last native state with its views
#: ("last"); outside the module, so that copying or pickling a predictor carries none of them
_CACHE: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def _entry(pred) -> dict:
    entry = _CACHE.get(pred)
    if entry is None:
        entry = _CACHE[pred] = {}
    return entry


def available() -> bool:
    """Whether numba is installed (the native kernels can run)."""
    return NUMBA_VERSION is not None


def native_applies(pred, y, state) -> bool:
    """Whether the step of ``pred`` on samples ``y`` may run natively: every condition of the module docstring that
    holds before reading the state (the kernel checks the streams' activity and samples)."""
    if NUMBA_VERSION is None or not settings.native_step.value():
        return False
    if torch.is_grad_enabled() or torch.jit.is_tracing() or torch.compiler.is_compiling():
        return False
    if type(y) is not torch.Tensor or y.dim() != 2 or y.device.type != "cpu":
        return False
    dtype = state.speed.dtype
    B, D = y.shape
    if y.dtype is not dtype or dtype not in _DTYPES or B > MAX_STREAMS or B != state.clock.shape[0] \
            or D != state.buffer.shape[-1] or state.log_belief.shape[-1] == 0:
        return False
    cfg = pred.config
    return cfg.phase == "belief" and int(cfg.belief_intent_points) == 0


def _prefix_constants(pred):
    """The prefix kernel's constants (a subset of :func:`_constants`' views)."""
    c = _constants(pred)
    return c[1], c[2], c[3], numpy_view(pred._belief_log_prior), c[4], c[5]


def numpy_view(t):
    return t.detach().contiguous().numpy()


def native_prefix_belief(pred, obs, t, keep):
    """``(origin, log_belief, speed, variance)`` of the prefixes ``obs`` (b, L, D) at ``t`` (b, L) samples after the
    onset, ``keep`` (b, L) bool, by the native kernel; None where it does not apply (the torch functions then run:
    ``belief_log_weights``, ``belief_moments``)."""
    if NUMBA_VERSION is None or not settings.native_step.value() or torch.is_grad_enabled() \
            or torch.jit.is_tracing() or torch.compiler.is_compiling():
        return None
    if obs.device.type != "cpu" or obs.dtype not in _DTYPES or obs.shape[0] > MAX_STREAMS or keep.dtype != torch.bool \
            or pred.config.phase != "belief":
        return None
    try:
        arrays = [np.ascontiguousarray(x.numpy()) for x in (obs, t.to(obs.dtype), keep)]
    except RuntimeError:
        return None
    from torchmotion.native.belief import prefix_belief

    log_belief, origin, speed, variance = (torch.from_numpy(a) for a in prefix_belief(*arrays,
                                                                                      *_prefix_constants(pred)))
    return origin, log_belief, speed, variance


def _constants(pred):
    """The kernel's constant arguments (numpy views of the predictor's buffers, numbers), cached on ``pred`` until a
    buffer is replaced (``MotionPredictor.refresh`` replaces those that hold Sigma_y), the config is replaced or the
    conditioning noise or the belief's temperature changes."""
    tables = pred._modules["tables"]
    buffers, own = tables._buffers, pred._buffers
    raw = pred._modules["params"]._parameters
    rho, weight = raw["raw_conditioning_noise"], raw["raw_belief_obs_weight"]  # (an optimiser changes them in place)
    entry = _entry(pred)
    hit = entry.get("constants")
    if hit is not None:
        key = hit[0]
        if key[0] is pred.config and key[1] is buffers["hb"] and key[2] is buffers["belief_table"] \
                and key[3] is buffers["noise"] and key[4] is buffers["duration"] and key[5] is buffers["log_prior"] \
                and key[6] is own["_belief_origin"] and key[7] is own["_max_duration"] and key[8] is rho \
                and key[9] == rho._version and key[10] is weight and key[11] == weight._version:
            return hit[1]
    from torchmotion.native.belief import phase_rate

    tb, cfg = pred.tables, pred.config

    def view(t):
        return t.detach().contiguous().numpy()

    values = (float(tb.rate), view(pred._belief_origin), view(pred._belief_speed),
              view(phase_rate(pred._belief_speed.double(), tb.duration_samples.double())), view(tb.belief_table),
              float(pred.belief_obs_weight.detach()), view(tb.log_prior), view(tb.duration), view(tb.hb),
              int(tb.grid_size), view(tb.noise), float(pred.conditioning_noise.detach()), float(cfg.conditioning_every),
              int(cfg.n_conditioning), float(cfg.end_phase), view(pred._max_duration), float(cfg.horizon))
    key = (cfg, buffers["hb"], buffers["belief_table"], buffers["noise"], buffers["duration"], buffers["log_prior"],
           own["_belief_origin"], own["_max_duration"], rho, rho._version, weight, weight._version)
    entry["constants"] = (key, values)
    return values


#: the state fields the kernel reads, in its order
_READ = ("active", "clock", "count", "buffer", "buffer_clock", "onset", "onset_clock", "speed", "variance",
         "log_posterior", "mu", "Sigma", "n_cond", "nis", "origin", "log_belief")


def _arrays(pred, state) -> list:
    """Numpy views of the state's fields of :data:`_READ`: those the last native step made, else made here (a state
    from the torch step, or one made with autograd on: RuntimeError)."""
    last = _entry(pred).get("last")
    if last is not None and last[0] is state:
        return last[1]
    return [getattr(state, name).numpy() for name in _READ]


def native_step(pred, y, state):
    """``pred.step(y, state)`` by the native kernels, or None where they do not apply (the caller then runs the torch
    step, which also checks the input)."""
    if not native_applies(pred, y, state):
        return None
    B = y.shape[0]
    if not (bool(state.active) if B == 1 else bool(state.active.all())):
        return None if B > 1 and bool(state.active.any()) else _idle_step(pred, y, state)
    try:
        arrays = _arrays(pred, state)
        yn = y.numpy()
    except RuntimeError:  # a tensor that requires grad (a state made with autograd on)
        return None
    from torchmotion.native.motion import OK, motion_step

    status, conditioned, any_ended, new, out = motion_step(np.ascontiguousarray(yn), _limit(y.dtype), *arrays,
                                                *_constants(pred))
    if status != OK:
        return None
    from torchmotion.online.state import PredictorState, StepOutput

    t = torch.from_numpy
    clock, count, buffer, buffer_clock, speed, variance, log_post, selected = (t(a) for a in new[:8])
    if conditioned:
        mu, Sigma, n_cond, nis = (t(a) for a in new[8:12])
        np_cond = new[8:12]
    else:  # no model crossed a mark: the state's own
        mu, Sigma, n_cond, nis = state.mu, state.Sigma, state.n_cond, state.nis
        np_cond = arrays[10:14]
    origin, log_belief = t(new[12]), t(new[13])
    phase, ended, timed_out, mean, std, nis_sel, start, onset, detected, valid = (t(a) for a in out)
    active = state.active
    output = StepOutput(active, detected, ended, onset, state.onset_clock, phase, speed, log_post, selected, mean,
                        std, nis_sel, valid, timed_out, start)
    new_state = PredictorState(clock, count, buffer, buffer_clock, *state[4:10], speed, variance, log_post, selected,
                               mu, Sigma, n_cond, nis, origin, log_belief)
    if any_ended:  # a motion ended: later matches must start after it (the torch step's reset)
        from torchmotion.online.onset import reset_rows

        rows, row_start = reset_rows(pred.config, state.rows, state.row_start, ended, False)
        new_state = new_state._replace(min_start=torch.where(ended, count, state.min_start), rows=rows,
                                       row_start=row_start, active=active & ~ended)
        _entry(pred)["last"] = None
    else:  # the next native step reads these views instead of making them again
        _entry(pred)["last"] = (new_state, [arrays[0], *new[:2], *new[2:4], arrays[5], arrays[6], *new[4:7],
                                                     *np_cond, new[12], new[13]])
    return output, new_state


def _onset_constants(pred):
    """The staggered rows' tables as the idle kernel reads them, or None where it does not apply (another onset rule,
    not the fused staggered rows, more than two joints: see :mod:`torchmotion.native.onset`)."""
    cfg, tb = pred.config, pred.tables
    if cfg.onset != "dtw" or cfg.onset_rows != "staggered" or tb.n_joints > 2:
        return None
    from torchmotion.online.onset import _staggered

    fused = _staggered(tb, cfg)[0]  # (cached per database and rule)
    if fused is None:
        return None
    entry = _entry(pred)
    hit = entry.get("onset")
    if hit is not None and hit[0] is fused:
        return hit[1]
    X, K = fused.restart_rows.shape
    M, N1 = fused.pad_cost.shape[0], fused.pad_cost.shape[-1]
    values = (int(cfg.every), numpy_view(fused.reference.reshape(-1, M, N1)), numpy_view(fused.pad_cost.reshape(M, N1)),
              numpy_view(fused.restart_cost.reshape(X, K)), numpy_view(fused.first_offset.reshape(X, K)),
              float(fused.big))
    entry["onset"] = (fused, values)
    return values


def _idle_step(pred, y, state):
    """The step of idle streams at a sample that is no onset check, natively (else None: the torch step)."""
    from torchmotion.functional.streaming_dtw import _MANY_CELLS

    constants = _onset_constants(pred)
    if constants is None or state.rows.numel() >= _MANY_CELLS or state.rows.dtype is not y.dtype:
        return None
    try:
        arrays = [t.numpy() for t in (state.active, state.clock, state.count, state.buffer, state.buffer_clock,
                                      state.rows, state.row_start)]
        yn = np.ascontiguousarray(y.numpy())
    except RuntimeError:
        return None
    from torchmotion.native.onset import idle_step

    every, *tables = constants
    cfg = pred.config
    lag = int(cfg.window) if cfg.onset_posture == "relative" else 0
    status, new, out = idle_step(yn, _limit(y.dtype), arrays[0], every, lag, state.min_start.numpy(), *arrays[1:],
                                 *tables)
    if status != 0:
        return None
    from torchmotion.online.state import PredictorState, StepOutput

    t = torch.from_numpy
    clock, count, buffer, buffer_clock, rows, row_start = (t(a) for a in new)
    detected, ended, onset, onset_time, phase, speed, log_post, selected, mean, std, nis, valid, start = \
        (t(a) for a in out)
    output = StepOutput(state.active, detected, ended, onset, onset_time, phase, speed, log_post, selected, mean, std,
                        nis, valid, ended, start)  # (timed_out: the same all-False tensor as ended, as the torch step)
    return output, PredictorState(clock, count, buffer, buffer_clock, rows, row_start, *state[6:])


_LIMITS: dict = {}


def _limit(dtype: torch.dtype) -> float:
    limit = _LIMITS.get(dtype)
    if limit is None:
        from torchmotion.online.predictor import sample_limit

        limit = _LIMITS[dtype] = sample_limit(dtype)
    return limit
