"""Count the ops of a step that would force a device-to-host sync on a GPU, on any device (issue 20, GPU-ready step).

:class:`SyncCounter` sees every op the step dispatches and counts those whose result the host must wait for on a
GPU: a tensor read as a Python number (``.item()``, ``bool()``, ``int()``, ``float()``: ``aten._local_scalar_dense``),
``tolist`` / ``numpy`` / ``cpu`` (read through ``__torch_function__``: ``tolist`` dispatches no aten op), ops whose
output shape depends on the data (``nonzero``, ``masked_select``, ``unique``, indexing or assigning with a boolean
mask, ``repeat_interleave`` without ``output_size``, ``bincount``) and ``equal``. On the CPU none of them waits for
anything; counting them there tells what the step would cost on a GPU before one is at hand. Each counted op keeps
the innermost frames of its Python stack inside ``torchmotion/`` (its call site).

    .venv/bin/python benchmarks/_syncs.py [--streams 1000] [--dtype float32]

prints syncs per step of ``MotionPredictor.step`` for 1 and 1,000 streams, idle and inside motions, and the call
sites they come from. Benchmarks only: the library never imports this module.
"""

from __future__ import annotations

import argparse
import collections
import statistics
import sys
import traceback
from pathlib import Path

import torch
from torch.overrides import TorchFunctionMode
from torch.utils._python_dispatch import TorchDispatchMode

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = str(ROOT / "torchmotion") + "/"

#: aten ops (overload packets) that always make the host wait for the device on a GPU
SYNC_OPS = {
    "_local_scalar_dense": "scalar read",  # .item(), bool(t), int(t), float(t)
    "item": "scalar read",  # the same under inference_mode (a leaf there: _local_scalar_dense is not dispatched)
    "is_nonzero": "scalar read",  # bool(t) under inference_mode
    "nonzero": "data-dependent shape",
    "masked_select": "data-dependent shape",
    "_unique": "data-dependent shape",
    "_unique2": "data-dependent shape",
    "unique_dim": "data-dependent shape",
    "unique_consecutive": "data-dependent shape",
    "bincount": "data-dependent shape",
    "equal": "scalar read",
}
#: Tensor methods that copy to the host without an aten op the dispatch mode sees (tolist) or that do on a GPU
HOST_METHODS = {"tolist", "numpy", "cpu"}


def _bool_index(indices) -> bool:
    return any(isinstance(i, torch.Tensor) and i.dtype in (torch.bool, torch.uint8) for i in indices or ())


def call_site(depth: int = 3) -> tuple[str, ...]:
    """The innermost ``depth`` frames of the current Python stack inside ``torchmotion/``, innermost first, as
    ``"online/predictor.py:185 step: <code>"``."""
    sites = []
    for frame in reversed(traceback.extract_stack()):
        if frame.filename.startswith(PACKAGE):
            sites.append(f"{frame.filename[len(PACKAGE):]}:{frame.lineno} {frame.name}: {(frame.line or '').strip()}")
            if len(sites) == depth:
                break
    return tuple(sites) or ("(outside torchmotion)",)


class _Dispatch(TorchDispatchMode):
    def __init__(self, record):
        super().__init__()
        self.record = record

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        name = func.overloadpacket.__name__
        if name in SYNC_OPS:
            self.record(name)
        elif name in ("index", "index_put", "index_put_", "_index_put_impl_") and _bool_index(args[1]):
            self.record(f"{name} (bool mask)")  # the mask's nonzero runs inside the kernel
        elif name == "repeat_interleave" and kwargs.get("output_size") is None and len(args) < 4:
            self.record(name)
        return func(*args, **kwargs)


class _Function(TorchFunctionMode):
    def __init__(self, record):
        super().__init__()
        self.record = record

    def __torch_function__(self, func, types, args=(), kwargs=None):
        name = getattr(func, "__name__", "")
        if name in HOST_METHODS and args and isinstance(args[0], torch.Tensor):
            self.record(name)
        return func(*args, **(kwargs or {}))


class SyncCounter:
    """Context manager counting the ops that force a host sync on a GPU (see the module's docstring).

    ``count`` is the number counted, ``ops`` a :class:`collections.Counter` by op name and ``sites`` one by
    ``(op, call site)`` (:func:`call_site`); ``reset()`` empties them.

    >>> with SyncCounter() as syncs:  # doctest: +SKIP
    ...     bool(torch.ones(2).any())
    >>> syncs.count  # doctest: +SKIP
    1
    """

    def __init__(self, sites: bool = True, depth: int = 3) -> None:
        self.with_sites, self.depth = sites, depth
        self.reset()

    def reset(self) -> None:
        self.count = 0
        self.ops: collections.Counter = collections.Counter()
        self.sites: collections.Counter = collections.Counter()

    def _record(self, name: str) -> None:
        self.count += 1
        self.ops[name] += 1
        if self.with_sites:
            self.sites[(name, call_site(self.depth))] += 1

    def __enter__(self) -> "SyncCounter":
        self._modes = [_Function(self._record), _Dispatch(self._record)]
        for mode in self._modes:
            mode.__enter__()
        return self

    def __exit__(self, *exc) -> None:
        for mode in reversed(self._modes):
            mode.__exit__(*exc)


# ----- measurement: syncs per step of MotionPredictor.step ------------------------------------------------------
def scenario_streams(db, B: int, staggered: bool, seed: int = 0) -> torch.Tensor:
    """``(B, T, D)`` recordings: each stream rests, plays one of the models at its own speed, and rests again;
    ``staggered`` spreads the rests (20-220 samples, as ``bench_online.py``'s many streams) so that streams are at
    different moments of their motions; else every stream rests 60 samples first (all idle, then all in motion)."""
    from benchmarks.bench_online import played

    torch.manual_seed(seed)

    def padded(Ys, n=350):
        return torch.cat([Ys, Ys[-1:].expand(max(0, n - len(Ys)), -1)])[:n]

    return torch.stack([padded(played(db[db.names[b % 3]], 0.8 + 0.45 * (b % 7) / 6,
                                      rest=20 + (b * 37) % 200 if staggered else 60)) for b in range(B)])


def measure(pred, streams: torch.Tensor, sites: bool = True) -> dict[str, list]:
    """Run ``streams`` through ``pred.step`` (under ``inference_mode``, as the live wrapper), counting the syncs of
    each step; steps are classed by the streams active before them: ``idle`` (none), ``motion`` (all), ``mixed``
    (some). Returns per class a list of ``(count, ops Counter, sites Counter)``, one per step."""
    B = streams.shape[0]
    state = pred.initial_state(B)
    result: dict[str, list] = {"idle": [], "motion": [], "mixed": []}
    counter = SyncCounter(sites=sites)
    with torch.inference_mode():
        for t in range(streams.shape[1]):
            n_active = int(state.active.sum())
            counter.reset()
            with counter:
                _, state = pred.step(streams[:, t], state)
            cls = "idle" if n_active == 0 else "motion" if n_active == B else "mixed"
            result[cls].append((counter.count, counter.ops.copy(), counter.sites.copy()))
    return result


def _short(site: tuple[str, ...]) -> str:
    inner = site[0]
    callers = " < ".join(s.split(":", 2)[0] + ":" + s.split(":", 2)[1].split(" ")[0] + " " + s.split(" ")[1].rstrip(":")
                         for s in site[1:])
    return inner + (f"   [< {callers}]" if callers else "")


def report(results: dict[str, dict[str, list]]) -> str:
    """The table of syncs per step (median, mean, min-max) per scenario, then mean syncs per step by call site."""
    lines = [f"{'scenario':<28} {'steps':>6} {'median':>7} {'mean':>7} {'min':>5} {'max':>5}  by op (mean per step)"]
    all_sites: collections.Counter = collections.Counter()
    columns = []
    for name, per_class in results.items():
        for cls, rows in per_class.items():
            if not rows:
                continue
            counts = [r[0] for r in rows]
            ops: collections.Counter = collections.Counter()
            for r in rows:
                ops.update(r[1])
            by_op = ", ".join(f"{op} {n / len(rows):.2f}" for op, n in ops.most_common())
            label = f"{name}, {cls}"
            lines.append(f"{label:<28} {len(rows):>6} {statistics.median(counts):>7.0f} {statistics.mean(counts):>7.2f} "
                         f"{min(counts):>5} {max(counts):>5}  {by_op}")
            sites: collections.Counter = collections.Counter()
            for r in rows:
                sites.update(r[2])
            columns.append((label, {k: v / len(rows) for k, v in sites.items()}))
            all_sites.update(sites)
    lines.append("")
    lines.append("mean syncs per step by call site (innermost torchmotion frame [< its callers]), one column per scenario:")
    lines.append("  ".join(f"[{i}] {label}" for i, (label, _) in enumerate(columns)))
    header = " ".join(f"{'[' + str(i) + ']':>6}" for i in range(len(columns)))
    lines.append(f"{header}  op                    site")
    for key, _ in sorted(all_sites.items(), key=lambda kv: (kv[0][1], kv[0][0])):
        op, site = key
        cells = " ".join(f"{col.get(key, 0.0):>6.2f}" for _, col in columns)
        lines.append(f"{cells}  {op:<21} {_short(site)}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], allow_abbrev=False)
    parser.add_argument("--streams", type=int, default=1000, help="the batch of the many-streams rows")
    parser.add_argument("--dtype", default="float32", choices=["float32", "float64"])
    args = parser.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    from benchmarks._machine import machine_header
    from benchmarks.bench_online import database
    from torchmotion.online import MotionPredictor, OnlineConfig

    torch.set_num_threads(1)
    print(machine_header(args.dtype))
    db = database(getattr(torch, args.dtype))
    pred = MotionPredictor(db, OnlineConfig())
    results = {
        "1 stream": measure(pred, scenario_streams(db, 3, staggered=False)[:1]),
        f"{args.streams} streams": measure(pred, scenario_streams(db, args.streams, staggered=False)),
        f"{args.streams} staggered": measure(pred, scenario_streams(db, args.streams, staggered=True)),
    }
    print(report(results))


if __name__ == "__main__":
    main()
