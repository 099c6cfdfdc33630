"""The MotionPredictor's streaming step as a TorchScript module that runs with torch alone (libtorch, C++).

``MotionPredictor.step`` is written for eager speed: it skips work with ``if bool(mask.any())`` when no stream
needs it, and loops "while some stream still needs a conditioning update". A traced graph would freeze whichever
branch the example took. Every skipped block is already masked (``torch.where`` on the same mask), so running it
unconditionally gives the same result; this module traces the step with

- every ``bool(mask.any())`` shortcut taken and every ``bool(mask.all())`` shortcut not taken (``bool`` is
  swapped for the trace only, inside the online and filter modules; see :class:`_TraceBool`; an unknown kind
  of test stops the export with an error rather than freezing a branch),
- the ``while`` loop of the conditioning at its bound (one masked update per 5 % crossing, 20), also through
  that ``bool``,
- every stage on the whole batch (``_compact`` gathers "the few streams that take part" with data-dependent
  sizes; the traced step runs the masked full-batch path, which the eager step takes for large shares),
- the IEKF at a fixed iteration count (``iekf_tol = 0``, ``iekf_max_iter = iekf_iterations``); the eager
  predictor compared against it must use the same two settings.

The traced module maps ``(y (B, D), *state)`` to ``(*outputs, *new_state)`` in the field orders of
``PredictorState`` and ``StepOutput`` (saved inside the file as ``state_fields.txt`` / ``output_fields.txt``, with
``joint_names.txt`` and ``rate.txt``); the idle state of the batch is in the buffers ``init_<field>``.
"""

from __future__ import annotations

import builtins
import contextlib
import linecache
import os
import sys
from pathlib import Path

import torch
from torch import Tensor, nn

from torchmotion._atomic import atomic_path

__all__ = ["export_torchscript", "scripted_step", "export_config"]


def _fields():
    from torchmotion.online.state import PredictorState, StepOutput

    return PredictorState._fields, StepOutput._fields



def export_config(config, iekf_iterations: int = 8):
    """The config the exported step implements: the same, with a fixed IEKF iteration count."""
    return config.replace(iekf_tol=0.0, iekf_max_iter=int(iekf_iterations))


class _Step(nn.Module):
    def __init__(self, predictor, initial_state) -> None:
        super().__init__()
        self.predictor = predictor
        # the idle state of the batch, readable from the saved module (C++: module.attr("init_<field>"))
        for name, value in zip(type(initial_state)._fields, initial_state):
            self.register_buffer(f"init_{name}", value.clone())

    def forward(self, y: Tensor, *state: Tensor):
        from torchmotion.online.state import PredictorState

        out, new = self.predictor.step(y, PredictorState(*state))
        return tuple(out) + tuple(new)


class _TraceBool:
    """Stand-in for ``bool`` inside the online modules while tracing: the masked, always-correct path is taken.

    The eager code skips work when it can: ``if bool(mask.any()):`` runs a masked block only when some stream
    needs it, ``... if bool(mask.all()) else mask`` drops a mask that selects everything, and
    ``if bool(done.all()): break`` stops converged iterations. For the trace, a ``.any()`` test is True (the
    block runs, masked), an ``.all()`` test is False (the mask is kept, the loop does not stop early: with
    ``iekf_tol = 0`` it never does eagerly either), and a ``while`` line is True ``loop_bound`` times per call
    (its body is masked too; the bound is the most iterations it can need, one per 5 % crossing).
    """

    def __init__(self, loop_bound: int) -> None:
        self.loop_bound = loop_bound
        self.counts: dict[tuple[str, int], int] = {}

    def __call__(self, value) -> bool:
        if not isinstance(value, Tensor):
            return builtins.bool(value)
        frame = sys._getframe(1)
        line = linecache.getline(frame.f_code.co_filename, frame.f_lineno).strip()
        if line.startswith("while"):
            key = (frame.f_code.co_filename, frame.f_lineno)
            self.counts[key] = self.counts.get(key, 0) + 1
            return self.counts[key] <= self.loop_bound
        if ".all()" in line and ".any()" not in line:
            return False
        if ".any()" in line and ".all()" not in line:
            return True
        raise RuntimeError(f"export: cannot tell how to trace the test {line!r} ({frame.f_code.co_filename}:"
                           f"{frame.f_lineno}); the streaming step changed, update torchmotion.training.scripted")


class _PadByConcat:
    """``torch.nn.functional`` with ``pad(..., value=v)`` done by concatenating ``full(v)`` blocks.

    TorchScript writes an integral float pad value (``BIG = 1e10``) as an int literal and then refuses to load it
    (``aten::pad`` wants ``float?``); ``torch.full`` takes any number, so the saved module loads. Same values.
    """

    def __getattr__(self, name):
        return getattr(torch.nn.functional, name)

    @staticmethod
    def pad(input: Tensor, pad, mode: str = "constant", value=None) -> Tensor:
        if mode != "constant" or value is None:
            return torch.nn.functional.pad(input, pad, mode=mode, value=value)
        out = input
        for k in range(len(pad) // 2):
            dim = out.dim() - 1 - k
            before, after = int(pad[2 * k]), int(pad[2 * k + 1])
            parts = []
            if before > 0:
                shape = list(out.shape)
                shape[dim] = before
                parts.append(torch.full(shape, value, dtype=out.dtype, device=out.device))
            parts.append(out)
            if after > 0:
                shape = list(out.shape)
                shape[dim] = after
                parts.append(torch.full(shape, value, dtype=out.dtype, device=out.device))
            out = torch.cat(parts, dim)
        return out


#: the modules whose ``bool`` tests the trace replaces (everything the streaming step runs that branches on data)
_TRACED_MODULES = ("torchmotion.online.predictor", "torchmotion.online.onset", "torchmotion.online.motion",
                   "torchmotion.online.steps", "torchmotion.functional.phase_filter",
                   "torchmotion.functional.phase_filter_table",
                   "torchmotion.functional.streaming_dtw", "torchmotion.functional.staggered_dtw",
                   "torchmotion.functional.staggered_live")


@contextlib.contextmanager
def _trace_all_blocks(loop_bound: int):
    import importlib

    import torchmotion.functional.streaming_dtw as dtw_module

    modules = [importlib.import_module(name) for name in _TRACED_MODULES]
    stand_in = _TraceBool(loop_bound)
    for module in modules:
        module.bool = stand_in
    saved_F = dtw_module.F
    dtw_module.F = _PadByConcat()
    try:
        yield
    finally:
        for module in modules:
            del module.bool
        dtw_module.F = saved_F


def scripted_step(database, config, batch_size: int = 1, iekf_iterations: int = 8) -> torch.jit.ScriptModule:
    """Trace the streaming step of ``MotionPredictor(database, export_config(config))`` for ``batch_size`` streams.

    The saved module holds the idle state of the batch as buffers ``init_<field>``.
    """
    import warnings

    from torchmotion.online import MotionPredictor

    predictor = MotionPredictor(database, export_config(config, iekf_iterations)).eval()
    # Eager step gathers the streams of a stage when few take part (data-dependent sizes): the traced step
    # always runs every stage on the whole batch, masked, which gives the same results.
    predictor._compact = lambda mask: None
    for p in predictor.parameters():
        p.requires_grad_(False)
    state = predictor.initial_state(batch_size)
    y = predictor.tables.prior_mean.new_zeros(batch_size, predictor.tables.n_joints)
    with _trace_all_blocks(config.n_conditioning), warnings.catch_warnings():
        warnings.simplefilter("ignore", torch.jit.TracerWarning)
        traced = torch.jit.trace(_Step(predictor, state), (y, *state), check_trace=False)
    return traced


def export_torchscript(checkpoint_path: str | os.PathLike, out: str | os.PathLike, batch_size: int = 1,
                       iekf_iterations: int = 8) -> Path:
    """TorchScript streaming step of a tuning checkpoint (or of a database file, with default settings)."""
    from torchmotion.models import MotionDatabase
    from torchmotion.online import OnlineConfig
    from torchmotion.training.checkpoint import CheckpointError, read_checkpoint

    try:
        checkpoint = read_checkpoint(checkpoint_path)
        database = checkpoint.database()
        config = OnlineConfig(**checkpoint.online)
    except CheckpointError as error:
        if "not a torchmotion tuning checkpoint" not in str(error):
            raise
        database, config = MotionDatabase.load(checkpoint_path), OnlineConfig()
    traced = scripted_step(database, config, batch_size, iekf_iterations)
    state_fields, output_fields = _fields()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    extra = {"state_fields.txt": "\n".join(state_fields), "output_fields.txt": "\n".join(output_fields),
             "joint_names.txt": "\n".join(database.joint_names), "rate.txt": repr(database.rate)}
    with atomic_path(out) as tmp:
        torch.jit.save(traced, str(tmp), _extra_files=extra)
    return out
