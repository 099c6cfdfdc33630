"""Kalman conditioning of one model's latent on one sample (:func:`torchmotion.online.steps.condition_on`) and the
tables' linear interpolation of ``H(s), b(s)`` (:meth:`ModelTables.interp_basis`), for one (stream, model).

The update is :func:`torchmotion.functional.conditioning._joint_update` written out: ``P = Sigma + q I``,
``S = H P H^T + R`` factored by Cholesky (never inverted), ``X = Ls^-1 [H P | nu]``, then ``Sigma' = P - W^T W``,
``mu' = mu + W^T w``, ``NIS = |w|^2`` from the Gram matrix of ``X``. The same exact posterior as torch's; the
sums run in another order, so they agree to round-off.
"""

from __future__ import annotations

import math

from torchmotion.native._jit import njit


@njit
def interp_basis_row(hb, grid_size, model, s, H, b):
    """``H(s), b(s)`` of ``model`` from the tables' ``hb`` rows ``[H | b | H' | b' | slopes]`` (M G, 2 F').

    Shape:
        H: (D, m) and b: (D,) written.
    """
    D, m = H.shape
    half = hb.shape[1] // 2
    x = min(max(s, 0.0), 1.0) * (grid_size - 1)
    i0 = min(int(x), grid_size - 2)
    w = x - i0
    row = model * grid_size + i0
    for d in range(D):
        for j in range(m):
            k = d * m + j
            H[d, j] = hb[row, k] + w * hb[row, half + k]
        k = D * m + d
        b[d] = hb[row, k] + w * hb[row, half + k]


@njit
def condition_one(mu, Sigma, H, b, noise, y, q, mu_out, Sigma_out, HP, S, X):
    """Condition ``N(mu, Sigma + q I)`` on ``y = H x + b + eps``, ``eps ~ N(0, diag(noise))``.

    ``HP`` (D, m), ``S`` (D, D), ``X`` (D, m + 1): scratch. Returns ``(nis, ok)``; ``ok`` False where ``S`` is not
    positive definite to working precision (the caller then takes the torch path, which jitters it).

    Shape:
        mu: (m,); Sigma: (m, m); H: (D, m); b, noise, y: (D,) -> mu_out (m,), Sigma_out (m, m).
    """
    D, m = H.shape
    # P = Sigma + q I, kept in Sigma_out (overwritten by the posterior below)
    for i in range(m):
        for j in range(m):
            Sigma_out[i, j] = Sigma[i, j]
        Sigma_out[i, i] += q
    for d in range(D):
        for j in range(m):
            acc = 0.0
            for k in range(m):
                acc += H[d, k] * Sigma_out[k, j]
            HP[d, j] = acc
    for d in range(D):
        for e in range(D):
            acc = 0.0
            for k in range(m):
                acc += HP[d, k] * H[e, k]
            S[d, e] = acc
        S[d, d] += noise[d]
    # Cholesky of S in place (lower triangle)
    for j in range(D):
        acc = S[j, j]
        for k in range(j):
            acc -= S[j, k] * S[j, k]
        if not acc > 0.0:  # also NaN
            return math.nan, False
        S[j, j] = math.sqrt(acc)
        for i in range(j + 1, D):
            acc = S[i, j]
            for k in range(j):
                acc -= S[i, k] * S[j, k]
            S[i, j] = acc / S[j, j]
    # X = Ls^-1 [HP | nu], nu = y - b - H mu (forward substitution)
    for d in range(D):
        acc = y[d] - b[d]
        for k in range(m):
            acc -= H[d, k] * mu[k]
        X[d, m] = acc
        for j in range(m):
            X[d, j] = HP[d, j]
    for d in range(D):
        for j in range(m + 1):
            acc = X[d, j]
            for k in range(d):
                acc -= S[d, k] * X[k, j]
            X[d, j] = acc / S[d, d]
    nis = 0.0
    for d in range(D):
        nis += X[d, m] * X[d, m]
    for i in range(m):
        acc = 0.0
        for d in range(D):
            acc += X[d, i] * X[d, m]
        mu_out[i] = mu[i] + acc
        for j in range(m):
            acc = 0.0
            for d in range(D):
                acc += X[d, i] * X[d, j]
            Sigma_out[i, j] -= acc
    return nis, True
