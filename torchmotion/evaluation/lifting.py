"""IV-E: lifting with onset detection and phase estimation switched off.

Each held-out lifting demonstration starts at its first sample and every model runs at phase speed 1, so the
phase of model ``a`` at time ``t`` is ``t / T_nom,a`` (clipped to 1). At 20/50/80 % of the demonstration's own
length the intent posterior (eq. 7, at most 30 observations spread evenly, uniform prior) picks a model among
squat, stoop and lift; the picked model is conditioned on the 5 % crossings of its phase and predicts the rest.
"""

from __future__ import annotations

import math

import torch

from torchmotion.evaluation import baselines as B
from torchmotion.evaluation import metrics as M
from torchmotion.evaluation.instances import _process_noise

__all__ = ["evaluate_lifting", "intent_at_unit_speed"]


def intent_at_unit_speed(db, y: torch.Tensor, rate: float, max_obs: int = 30) -> torch.Tensor:
    """Log-posterior over the database of the observed samples, each model at phase ``t / T_nom``.

    Shape:
        y (T, D) -> (M,).
    """
    n = y.shape[0]
    idx = torch.linspace(0, n - 1, min(n, max_obs)).round().long().unique()
    t = idx.to(torch.float64) / rate
    logs = []
    with torch.no_grad():
        for model in db.models:
            dtype = model.prior_mean.dtype
            s = (t / float(model.duration)).clamp(0.0, 1.0).to(dtype)
            logs.append(model.log_prob(y[idx].to(dtype), s).double().reshape(()))
    log_lik = torch.stack(logs)
    log_prior = getattr(db, "log_prior", None)
    log_prior = torch.full_like(log_lik, -math.log(len(logs))) if log_prior is None else log_prior.double()
    return torch.log_softmax(log_lik + log_prior, -1)


def evaluate_lifting(state, kind: str, fold, db, ocfg) -> None:
    rate = float(state.info["rate"])
    names = list(db.names)
    rho2 = _process_noise(ocfg)
    every = float(getattr(ocfg, "conditioning_every", 0.05))
    max_obs = int(getattr(ocfg, "max_intent_obs", 30))
    records = state.lifting.setdefault(kind, [])
    for k, demo in enumerate(fold.lift_test):
        Y = demo.to(torch.float64)
        n = Y.shape[0]
        for level in [float(x) for x in state.cfg["evaluation"]["levels"]]:
            c = int(round(level * (n - 1)))
            post = intent_at_unit_speed(db, Y[: c + 1], rate, max_obs)
            sel = int(torch.argmax(post))
            model = db.models[sel]
            T_nom = float(model.duration)
            phases_obs = (torch.arange(c + 1, dtype=torch.float64) / rate / T_nom).clamp(0, 1)
            future = B.future_phases(0, c, 1.0, T_nom, rate)
            truth = Y[c + 1 :]
            mean, std, _ = B.conditioned_prediction(model, phases_obs, Y[: c + 1], float(phases_obs[-1]), future,
                                                    rho2, every)
            m_mean, m_std = B.predictive_mean_std(model, future)
            records.append({
                "fold": fold.name, "demo": k, "level": level, "selected": names[sel], "correct": names[sel] == "lift",
                "framework": M.prediction_score(mean, truth, std),
                "model_mean": M.prediction_score(m_mean, truth, m_std),
                "hold_last": M.prediction_score(B.hold_last(Y[c], min(truth.shape[0], future.shape[0])), truth),
            })
