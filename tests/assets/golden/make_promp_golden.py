"""Make ``promp_movement_primitives.npz``: ProMP outputs of movement-primitives (the peer library) on fixed data.

Run from the repository root with the bench extras installed (``pip install movement-primitives``):

    .venv/bin/python tests/assets/golden/make_promp_golden.py

movement-primitives is configured with the bases torchmotion uses (``K`` normalised Gaussians, centres
``linspace(0, 1, K)``, its default overlap 0.7 = torchmotion's default width). The weight distribution is built
here, independently of torchmotion, from movement-primitives' own per-demonstration ridge weights: the ML mean
and covariance (``np.cov(bias=True)``) plus ``covariance_jitter * mean(diag) * I``. The observation noise is the
per-joint mean squared residual of those fits. Conditioning chains ``condition_position`` over the via-points
with the noise as their covariance. movement-primitives rescales query-time arrays in place (``T /= max(T)``),
so every query uses a fresh full grid on [0, 1].
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from movement_primitives.promp import ProMP

OUT = Path(__file__).with_name("promp_movement_primitives.npz")
N_DEMOS, N_SAMPLES, N_JOINTS, N_BASIS, N_QUERY = 8, 50, 2, 10, 61
RIDGE, COVARIANCE_JITTER = 1e-6, 1e-5


def demonstrations(rng: np.random.Generator) -> np.ndarray:
    s = np.linspace(0, 1, N_SAMPLES)
    a = rng.normal(size=(N_DEMOS, 4))
    hip = 40 * np.sin(np.pi * s) * (1 + 0.1 * a[:, :1]) + 5 * a[:, 1:2] * s
    knee = 60 * np.sin(np.pi * s) ** 2 * (1 + 0.1 * a[:, 2:3]) + 3 * a[:, 3:4] * np.cos(2 * np.pi * s)
    return np.stack([hip, knee], -1) + 0.5 * rng.normal(size=(N_DEMOS, N_SAMPLES, N_JOINTS))


def grid(n: int) -> np.ndarray:
    return np.linspace(0.0, 1.0, n)  # fresh array each time: movement-primitives modifies it in place


def main() -> None:
    rng = np.random.default_rng(20240613)
    Y = demonstrations(rng)
    promp = ProMP(n_dims=N_JOINTS, n_weights_per_dim=N_BASIS)
    W = np.stack([promp.weights(grid(N_SAMPLES), y, lmbda=RIDGE) for y in Y])
    mean = W.mean(0)
    cov = np.cov(W.T, bias=True)
    cov = cov + COVARIANCE_JITTER * np.mean(np.diag(cov)) * np.eye(cov.shape[0])
    promp.from_weight_distribution(mean, cov)
    fits = np.stack([promp.trajectory_from_weights(grid(N_SAMPLES), w) for w in W])
    noise = ((Y - fits) ** 2).mean((0, 1))

    via_index = np.array([5, 15, 22])
    via_phases = via_index / (N_SAMPLES - 1)
    via_values = Y[0, via_index] + np.array([2.0, -3.0])
    cond = promp
    for t, y in zip(via_phases, via_values):
        cond = cond.condition_position(y, y_cov=np.diag(noise), t=t, t_max=1.0)

    np.savez_compressed(
        OUT,
        demos=Y, n_basis=N_BASIS, ridge=RIDGE, covariance_jitter=COVARIANCE_JITTER, n_query=N_QUERY,
        weights=W, noise=noise,
        mean=promp.mean_trajectory(grid(N_QUERY)), var=promp.var_trajectory(grid(N_QUERY)),
        mean_velocity=promp.mean_velocities(grid(N_QUERY)),
        via_phases=via_phases, via_values=via_values, cond_weight_mean=cond.weight_mean,
        cond_mean=cond.mean_trajectory(grid(N_QUERY)), cond_var=cond.var_trajectory(grid(N_QUERY)),
    )
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
