"""Scores of the tuning objective per progress level: intent accuracy, prediction error, log predictive density.

Shared by the Lightning system (validation/test logging) and by the fold report, which scores the study's
hand-set values and the tuned ones on the same pairs without Lightning.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import torch

from torchmotion.evaluation.metrics import NOMINAL, z_two_sided
from torchmotion.training.objective import Episode, EpisodeResult, run_episode

__all__ = ["LevelScores", "score_pairs", "level_name"]


def level_name(level: float) -> str:
    """``0.2 -> "20"``: the suffix of per-level metric names (``val/intent_accuracy_20``)."""
    return f"{round(100 * level):d}"


class LevelScores:
    """Running sums of per-episode scores, overall and per progress level.

    Args:
        levels: progress levels to report separately (episodes at other progress count only overall).
    """

    def __init__(self, levels: Sequence[float] = (0.2, 0.5, 0.8)) -> None:
        self.levels = tuple(float(x) for x in levels)
        self._sums: dict[str, dict[str, float]] = {}

    def _add(self, key: str, result: EpisodeResult, select: torch.Tensor, inside: torch.Tensor | None) -> None:
        n = int(select.sum())
        if n == 0:
            return
        s = self._sums.setdefault(key, {"n": 0, "nlpd": 0.0, "correct": 0.0, "rmse": 0.0, "cross_entropy": 0.0})
        s["n"] += n
        s["nlpd"] += float(result.nlpd.detach()[select].sum())
        s["correct"] += float(result.correct[select].sum())
        s["rmse"] += float(result.rmse.detach()[select].sum())
        s["cross_entropy"] += float(result.cross_entropy.detach()[select].sum())
        s["active"] = s.get("active", 0.0) + float(result.active[select].sum())
        if inside is not None:  # (B, F*D, Q) elements inside each nominal band, NaN-free count in the last slot
            counts = inside[select].sum((0, 1))
            s["elements"] = s.get("elements", 0.0) + float(counts[-1])
            for q, c in zip(NOMINAL, counts[:-1].tolist()):
                s[f"inside_{q}"] = s.get(f"inside_{q}", 0.0) + c

    def update(self, result: EpisodeResult, progress: torch.Tensor, y_future: torch.Tensor | None = None) -> None:
        """Add a batch; with the true futures ``y_future`` also the coverage of the central bands of every level of
        :data:`NOMINAL` (``|y - mean| <= z_q std`` per future element, over the finite ones).

        Shape:
            result fields (B,) (mean, std (B, F, D)); progress (B,); y_future (B, F, D).
        """
        # pairs whose motion was not found (start="stream") have no forecast: counted only in "active"
        scored = result.active & torch.isfinite(result.nlpd.detach())
        inside = None
        if y_future is not None:
            mean, std = result.mean.detach().flatten(1), result.std.detach().flatten(1)
            error = (y_future.to(mean.dtype).flatten(1) - mean).abs()
            finite = torch.isfinite(error) & torch.isfinite(std)
            z = torch.tensor([z_two_sided(q) for q in NOMINAL], dtype=mean.dtype)
            inside = torch.cat([(error[..., None] <= z * std[..., None]) & finite[..., None], finite[..., None]],
                               -1).to(mean.dtype)  # (B, F*D, Q + 1)
        self._add("all", result, scored, inside)
        for level in self.levels:
            self._add(level_name(level), result, scored & ((progress - level).abs() < 1e-6), inside)

    def compute(self) -> dict[str, float]:
        """``{"nlpd": .., "lpd": .., "intent_accuracy": .., "rmse": .., "cross_entropy": .., "nlpd_20": .., ...}``, and
        with true futures given to :meth:`update` the share of future elements inside each nominal band
        (``coverage_95``, ``coverage_95_20``, ...)."""
        out: dict[str, float] = {}
        for key, s in self._sums.items():
            suffix = "" if key == "all" else f"_{key}"
            n = max(s["n"], 1)
            out[f"nlpd{suffix}"] = s["nlpd"] / n
            out[f"lpd{suffix}"] = -s["nlpd"] / n
            out[f"intent_accuracy{suffix}"] = s["correct"] / n
            out[f"rmse{suffix}"] = s["rmse"] / n
            out[f"cross_entropy{suffix}"] = s["cross_entropy"] / n
            out[f"count{suffix}"] = float(s["n"])
            if s.get("elements"):
                for q in NOMINAL:
                    out[f"coverage_{round(100 * q)}{suffix}"] = s[f"inside_{q}"] / s["elements"]
        return out


@torch.no_grad()
def score_pairs(predictor, batches: Iterable[Episode], levels: Sequence[float] = (0.2, 0.5, 0.8),
                **options) -> dict[str, float]:
    """Score a predictor at its current parameter values on ``batches`` of pairs (see :meth:`LevelScores.compute`
    for the keys); ``options`` go to :func:`~torchmotion.training.objective.run_episode` (``start``, ...)."""
    scores = LevelScores(levels)
    for batch in batches:
        scores.update(run_episode(predictor, batch, **options), batch.progress, batch.y_future)
    return scores.compute()
