"""Scores of the tuning objective per progress level: intent accuracy, prediction error, log predictive density.

Shared by the Lightning system (validation/test logging) and by the fold report, which scores the study's
hand-set values and the tuned ones on the same pairs without Lightning.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import torch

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

    def _add(self, key: str, result: EpisodeResult, select: torch.Tensor) -> None:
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

    def update(self, result: EpisodeResult, progress: torch.Tensor) -> None:
        """Add a batch. Shape: result fields (B,), progress (B,)."""
        # pairs whose motion was not found (start="stream") have no forecast: counted only in "active"
        scored = result.active & torch.isfinite(result.nlpd.detach())
        self._add("all", result, scored)
        for level in self.levels:
            self._add(level_name(level), result, scored & ((progress - level).abs() < 1e-6))

    def compute(self) -> dict[str, float]:
        """``{"nlpd": .., "lpd": .., "intent_accuracy": .., "rmse": .., "cross_entropy": .., "nlpd_20": .., ...}``."""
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
        return out


@torch.no_grad()
def score_pairs(predictor, batches: Iterable[Episode], levels: Sequence[float] = (0.2, 0.5, 0.8),
                **options) -> dict[str, float]:
    """Score a predictor at its current parameter values on ``batches`` of pairs (see :meth:`LevelScores.compute`
    for the keys); ``options`` go to :func:`~torchmotion.training.objective.run_episode` (``start``, ...)."""
    scores = LevelScores(levels)
    for batch in batches:
        scores.update(run_episode(predictor, batch, **options), batch.progress)
    return scores.compute()
