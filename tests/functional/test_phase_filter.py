"""IEKF on the phase speed: against a NumPy float64 matrix-form reference, speed recovery, constraint."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from torchmotion.functional.phase_filter import DEFAULT_P0, iekf_phase_update
from torchmotion.functional.phase_filter_table import iekf_phase_update_table

AMPL = np.array([[30.0, 20.0], [25.0, 35.0]])  # (M, D): two toy models of D=2 joints


def toy_mean(s: torch.Tensor):
    """m(s) = [a1 sin(pi s), a2 (1 - cos(2 pi s))/2] per model; returns (mean, dmean) (*B, M, D)."""
    a = torch.as_tensor(AMPL, dtype=s.dtype)
    mean = torch.stack([torch.sin(math.pi * s), 0.5 * (1 - torch.cos(2 * math.pi * s))], -1) * a
    dmean = torch.stack([math.pi * torch.cos(math.pi * s), math.pi * torch.sin(2 * math.pi * s)], -1) * a
    return mean, dmean


def toy_mean_np(s, m):
    a = AMPL[m]
    return (np.array([math.sin(math.pi * s), 0.5 * (1 - math.cos(2 * math.pi * s))]) * a,
            np.array([math.pi * math.cos(math.pi * s), math.pi * math.sin(2 * math.pi * s)]) * a)


def reference_iekf(v, P, t, z, T, r, Q, tol=1e-6, max_iter=200):
    """Textbook matrix-form IEKF with Simon & Chia's gain projection and the Joseph form (one model)."""
    v_prior, p_prior = v, P + Q
    D = z.shape[0]
    R = r * np.eye(D)
    vi = v_prior
    for _ in range(max_iter):
        s = vi * t / T
        m, dm = toy_mean_np(s, MODEL)
        J = (dm * t / T).reshape(D, 1)
        S = J @ J.T * p_prior + R
        K = np.linalg.solve(S, J * p_prior).T  # (1, D) = P J^T S^-1
        nu = (z - m - J[:, 0] * (v_prior - vi)).reshape(D, 1)
        v_new = min(max(v_prior + (K @ nu).item(), 0.0), T / t)
        step = abs(v_new - vi)
        vi = v_new
        if step < tol:
            break
    # gain and Joseph-form covariance with the Jacobian at the final estimate
    m, dm = toy_mean_np(vi * t / T, MODEL)
    J = (dm * t / T).reshape(D, 1)
    S = J @ J.T * p_prior + R
    K = np.linalg.solve(S, J * p_prior).T
    nu = (z - m - J[:, 0] * (v_prior - vi)).reshape(D, 1)
    v_unc = v_prior + (K @ nu).item()
    v_clip = min(max(v_unc, 0.0), T / t)
    if v_clip != v_unc:  # project the gain onto the active constraint, minimum trace (Simon & Chia)
        w = np.linalg.solve(S, nu).T  # nu^T S^-1
        K = K - ((K @ nu).item() - (v_clip - v_prior)) * w / (w @ nu).item()
    IKH = 1.0 - (K @ J).item()
    P_post = IKH * p_prior * IKH + (K @ R @ K.T).item()
    return vi, P_post


MODEL = 0


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_matches_matrix_form_reference(dtype):
    global MODEL
    rng = np.random.default_rng(1)
    T = np.array([1.5, 2.0])
    r = np.array([4.0, 9.0])
    Q = 1e-3
    cases = []
    for _ in range(6):
        v = rng.uniform(0.7, 1.3, size=2)
        P = rng.uniform(0.001, 0.05, size=2)
        t = rng.uniform(0.1, 1.4)
        z = rng.normal(0, 1, size=2) * 3 + toy_mean_np(min(1.0, 1.1 * t / 1.5), 0)[0]
        cases.append((v, P, t, z))
    # one case driven hard against the s <= 1 bound so the projection is exercised
    cases.append((np.array([1.3, 1.3]), np.array([0.05, 0.05]), 1.4, np.array([-10.0, 5.0])))
    V = torch.tensor(np.stack([c[0] for c in cases]), dtype=dtype)
    P = torch.tensor(np.stack([c[1] for c in cases]), dtype=dtype)
    t = torch.tensor([c[2] for c in cases], dtype=dtype)
    Z = torch.tensor(np.stack([c[3] for c in cases]), dtype=dtype)
    # tight tolerance: the batch iterates until its slowest member converges, the reference per model
    tight = 1e-12 if dtype == torch.float64 else 1e-6
    out = iekf_phase_update(V, P, t, Z, toy_mean, torch.tensor(T, dtype=dtype), torch.tensor(r, dtype=dtype), Q,
                            tol=tight, safeguard=False)
    tol = 1e-4 if dtype == torch.float32 else 1e-8
    n_clipped = 0
    for i, (v, p, ti, z) in enumerate(cases):
        for m in range(2):
            MODEL = m
            ref_v, ref_p = reference_iekf(v[m], p[m], ti, z, T[m], r[m], Q, tol=1e-12)
            n_clipped += ref_v * ti / T[m] >= 1 - 1e-12
            assert float(out.speed[i, m]) == pytest.approx(ref_v, rel=tol, abs=tol)
            assert float(out.variance[i, m]) == pytest.approx(ref_p, rel=10 * tol, abs=tol * 1e-2)
    MODEL = 0
    assert n_clipped >= 1  # the constrained branch was compared too


@pytest.mark.parametrize("true_speed", [0.8, 1.0, 1.25])
def test_recovers_known_speed(true_speed):
    torch.manual_seed(0)
    rate, T = 100.0, torch.tensor([1.5, 1.5], dtype=torch.float64)
    n = int(1.5 / true_speed * rate)
    v = torch.ones(1, 2, dtype=torch.float64)
    P = torch.full((1, 2), DEFAULT_P0, dtype=torch.float64)
    for k in range(1, n):
        t = torch.tensor([k / rate], dtype=torch.float64)
        s = min(1.0, true_speed * k / rate / 1.5)
        z = toy_mean(torch.tensor([[s, s]], dtype=torch.float64))[0][:, 0] + torch.randn(1, 2, dtype=torch.float64)
        out = iekf_phase_update(v, P, t, z, toy_mean, T, torch.tensor([4.0, 4.0], dtype=torch.float64), 1e-4)
        v, P = out.speed, out.variance
        assert 0.0 <= float(out.phase.min()) and float(out.phase.max()) <= 1.0
    assert float(v[0, 0]) == pytest.approx(true_speed, rel=0.04)
    assert float(out.phase[0, 0]) > 0.9


def test_constraint_keeps_phase_in_unit_interval():
    # observations far past the end of the motion push v up; the clipped phase stays at 1
    v = torch.full((5, 2), 1.2)
    P = torch.full((5, 2), 0.5)
    t = torch.linspace(0.2, 3.0, 5)
    z = torch.full((5, 2), -40.0)
    out = iekf_phase_update(v, P, t, z, toy_mean, torch.tensor([1.5, 2.0]), torch.tensor([1.0, 1.0]), 1e-3)
    assert torch.all(out.phase >= 0) and torch.all(out.phase <= 1)
    assert torch.all(out.speed >= 0) and torch.all(out.speed * t[:, None] / torch.tensor([1.5, 2.0]) <= 1 + 1e-6)
    assert torch.all(out.variance > 0)


def test_gradients_reach_q_and_r():
    Q = torch.tensor(1e-3, dtype=torch.float64, requires_grad=True)
    r = torch.tensor([4.0, 9.0], dtype=torch.float64, requires_grad=True)
    v = torch.ones(3, 2, dtype=torch.float64)
    P = torch.full((3, 2), DEFAULT_P0, dtype=torch.float64)
    t = torch.tensor([0.3, 0.6, 0.9], dtype=torch.float64)
    z = toy_mean(torch.tensor([[0.25, 0.25], [0.45, 0.45], [0.7, 0.7]], dtype=torch.float64))[0][:, 0]
    out = iekf_phase_update(v, P, t, z, toy_mean, torch.tensor([1.5, 2.0], dtype=torch.float64), r, Q)
    (out.speed.sum() + out.variance.sum()).backward()
    assert Q.grad is not None and torch.isfinite(Q.grad) and Q.grad != 0
    assert torch.all(torch.isfinite(r.grad)) and torch.all(r.grad != 0)


def wavy(s):
    return (30 * torch.sin(6 * math.pi * s))[..., None], (180 * math.pi * torch.cos(6 * math.pi * s))[..., None]


def test_safeguard_converges_where_the_plain_iteration_cycles():
    """On a wavy mean and observations it fits badly, plain Gauss-Newton cycles for 200 iterations in many
    cases; with the damping every case converges, to a stationary point of the MAP objective."""
    g = torch.Generator().manual_seed(0)
    n = 300
    v = 0.5 + torch.rand(n, 1, generator=g, dtype=torch.float64)
    P = 0.5 * torch.rand(n, 1, generator=g, dtype=torch.float64)
    t = 0.2 + 1.3 * torch.rand(n, generator=g, dtype=torch.float64)
    z = (torch.rand(n, 1, generator=g, dtype=torch.float64) - 0.5) * 80
    T, r, Q = torch.tensor([2.0], dtype=torch.float64), torch.tensor([0.5], dtype=torch.float64), 1e-4
    cycling = 0
    for i in range(0, n, 10):
        one = (v[i : i + 1], P[i : i + 1], t[i : i + 1], z[i : i + 1], wavy, T, r, Q)
        cycling += iekf_phase_update(*one, safeguard=False).iterations == 200
    assert cycling >= 2
    out = iekf_phase_update(v, P, t, z, wavy, T, r, Q, tol=1e-10)
    assert out.iterations < 200
    ratio = (t / T)[:, None]
    m, dm = wavy(out.speed * ratio)
    grad = (out.speed - v) / (P + Q) - (dm[..., 0] * ratio) * (z - m[..., 0]) / r
    inside = (out.speed > 1e-9) & (out.speed * ratio < 1 - 1e-9)
    assert inside.sum() > n / 2
    curvature = 1 / (P + Q) + (dm[..., 0] * ratio) ** 2 / r  # Gauss-Newton curvature: grad / curvature is in v units
    assert float((grad / curvature)[inside].abs().max()) < 1e-5


def random_filters(n: int = 40, seed: int = 3):
    """``n`` random two-model filter problems on ``toy_mean`` (float64): prior ``(v, P)``, elapsed ``t``,
    observation ``z``, durations ``T`` and noise ``r``."""
    dtype = torch.float64
    g = torch.Generator().manual_seed(seed)
    v = 0.8 + 0.4 * torch.rand(n, 2, generator=g, dtype=dtype)
    P = 0.002 + 0.02 * torch.rand(n, 2, generator=g, dtype=dtype)
    t = 0.2 + 1.0 * torch.rand(n, generator=g, dtype=dtype)
    z = toy_mean((1.1 * t / 1.5).clamp(max=1.0)[:, None].expand(n, 2))[0][:, 0] \
        + 2 * torch.randn(n, 2, generator=g, dtype=dtype)
    T, r = torch.tensor([1.5, 2.0], dtype=dtype), torch.tensor([4.0, 9.0], dtype=dtype)
    return v, P, t, z, T, r


def test_secant_safeguard_reaches_the_textbook_fixed_point_with_the_implicit_gradient():
    """The safeguarded iteration (secant steps) converges to the plain Gauss-Newton fixed point in fewer
    iterations, and its gradient is that of the fixed point (central difference of converged solutions)."""
    dtype = torch.float64
    v, P, t, z, T, r = random_filters()

    def solve(Q, safeguard, tol=1e-13):
        return iekf_phase_update(v, P, t, z, toy_mean, T, r, Q, tol=tol, safeguard=safeguard)

    plain, fast = solve(1e-3, False), solve(1e-3, True)
    assert (plain.iterations < 200) and (fast.iterations <= plain.iterations)
    torch.testing.assert_close(fast.speed, plain.speed, atol=1e-10, rtol=0)
    torch.testing.assert_close(fast.variance, plain.variance, atol=1e-10, rtol=1e-8)
    # at the default tolerance the secant iteration needs fewer iterations than Gauss-Newton
    assert solve(1e-3, True, 1e-6).iterations < solve(1e-3, False, 1e-6).iterations
    Q = torch.tensor(1e-3, dtype=dtype, requires_grad=True)
    (grad,) = torch.autograd.grad(solve(Q, True).speed.sum(), Q)
    h = 1e-6
    numeric = (solve(1e-3 + h, False).speed.sum() - solve(1e-3 - h, False).speed.sum()) / (2 * h)
    assert float(grad) == pytest.approx(float(numeric), rel=1e-4)


def table_mean(G: int = 101):
    """``toy_mean`` as a piecewise-linear table on G grid points (values and exact derivatives interpolated,
    like the predictor's tables); with ``slopes=True`` it also returns the cell slopes of both interpolants."""
    grid = torch.linspace(0, 1, G, dtype=torch.float64)
    m, dm = toy_mean(grid[:, None].expand(G, 2))  # (G, M, D)

    def fn(s, slopes=False):
        x = s.clamp(0, 1) * (G - 1)
        i0 = x.detach().floor().clamp(max=G - 2).long()
        w = (x - i0).unsqueeze(-1)
        idx = torch.arange(2).expand_as(i0)
        m0, m1, d0, d1 = m[i0, idx], m[i0 + 1, idx], dm[i0, idx], dm[i0 + 1, idx]
        out = (m0 + w * (m1 - m0), d0 + w * (d1 - d0))
        return out + ((m1 - m0) * (G - 1), (d1 - d0) * (G - 1)) if slopes else out
    return fn


def test_newton_steps_reach_the_gauss_newton_fixed_point_with_the_implicit_gradient():
    """A mean function that returns its exact slopes gets Newton steps: the same fixed point as plain Gauss-Newton
    (1e-10) in fewer iterations, a clipped fixed point at s = 1 reached exactly, and the implicit gradient."""
    dtype = torch.float64
    v, P, t, z, T, r = random_filters()
    v[-1], t[-1], z[-1] = 1.3, 1.4, torch.tensor([-10.0, 5.0], dtype=dtype)  # pushed past s = 1: clipped
    fn = table_mean()
    newton_fn = lambda s: fn(s, slopes=True)  # noqa: E731

    def solve(Q, mean_fn, safeguard=True, tol=1e-13):
        return iekf_phase_update(v, P, t, z, mean_fn, T, r, Q, tol=tol, safeguard=safeguard)

    plain, newton = solve(1e-3, fn, False), solve(1e-3, newton_fn)
    assert plain.iterations < 200 and newton.iterations < plain.iterations
    torch.testing.assert_close(newton.speed, plain.speed, atol=1e-10, rtol=0)
    torch.testing.assert_close(newton.variance, plain.variance, atol=1e-10, rtol=1e-8)
    v_max = 1.0 / (t[-1] / T)  # as the filter computes it
    assert float(newton.phase[-1, 0]) == 1.0 and float(newton.speed[-1, 0]) <= float(v_max[0])
    # at the default tolerance Newton needs fewer iterations than the secant safeguard
    assert solve(1e-3, newton_fn, tol=1e-6).iterations < solve(1e-3, fn, tol=1e-6).iterations
    Q = torch.tensor(1e-3, dtype=dtype, requires_grad=True)
    (grad,) = torch.autograd.grad(solve(Q, newton_fn).speed.sum(), Q)
    h = 1e-6
    numeric = (solve(1e-3 + h, fn, False).speed.sum() - solve(1e-3 - h, fn, False).speed.sum()) / (2 * h)
    assert float(grad) == pytest.approx(float(numeric), rel=1e-4)


def mean_table(G: int = 101):
    """``toy_mean`` of both models as ``ModelTables.mean`` lays it out: rows ``[m | m' | dm | dm']`` per grid
    point (increments to the next point, zero at the last), model a's rows a G ... a G + G - 1."""
    grid = torch.linspace(0, 1, G, dtype=torch.float64)
    m, dm = toy_mean(grid[:, None].expand(G, 2))  # (G, M, D)
    values = torch.cat([m, dm], -1).transpose(0, 1)  # (M, G, 2D)
    inc = torch.cat([values[:, 1:] - values[:, :-1], torch.zeros_like(values[:, :1])], 1)
    return torch.cat([values, inc], -1).reshape(2 * G, -1), torch.arange(2) * G


@pytest.mark.parametrize("window", [1, 8])
def test_table_update_is_the_exact_fixed_point_with_the_implicit_gradient(window):
    """The direct search on the table gives the plain Gauss-Newton fixed point on the same piecewise-linear table
    (1e-10; window 1 forces several passes), clipped fixed points at s = 1 and s = 0 exactly, the same covariance,
    and the implicit gradient."""
    dtype = torch.float64
    v, P, t, z, T, r = random_filters()
    v[-2], t[-2], z[-2] = 1.3, 1.4, torch.tensor([-10.0, 5.0], dtype=dtype)  # pushed past s = 1
    v[-1], t[-1], z[-1] = 0.02, 0.3, torch.tensor([-30.0, -30.0], dtype=dtype)  # pulled below s = 0
    table, offset = mean_table()
    fn = table_mean()

    def direct(Q):
        return iekf_phase_update_table(v, P, t, z, table, offset, T, r, Q, window=window)

    plain, fast = iekf_phase_update(v, P, t, z, fn, T, r, 1e-3, tol=1e-13, safeguard=False), direct(1e-3)
    assert plain.iterations < 200 and fast.iterations < 20
    torch.testing.assert_close(fast.speed, plain.speed, atol=1e-10, rtol=0)
    torch.testing.assert_close(fast.variance, plain.variance, atol=1e-10, rtol=1e-8)
    v_max = 1.0 / (t[-2] / T)  # as the filter computes it
    assert float(fast.speed[-2, 0]) == float(v_max[0]) and float(fast.speed[-1, 0]) == 0.0  # the clipped ends
    Q = torch.tensor(1e-3, dtype=dtype, requires_grad=True)
    (grad,) = torch.autograd.grad(direct(Q).speed[:-2].sum(), Q)
    h = 1e-6
    numeric = (direct(1e-3 + h).speed[:-2].sum() - direct(1e-3 - h).speed[:-2].sum()) / (2 * h)
    assert float(grad) == pytest.approx(float(numeric), rel=1e-5)


def test_scan_table_gives_the_stationarity_function_at_the_nodes():
    """The search's one product per node, [m'_q | -m'_q . m_q | -k | e_q] . [pc z | pc | r h | 0] + r v^-, is
    F(v_q) = r (v^- - v_q) + P c m'_q . (z - m_q) at the node's speed v_q = k h; e_q marks the clipped ends (+1 at
    s = 0, -1 at s = 1); the rows lie padded by G zero rows on each side, then reversed (node q of model a at
    G + a G + q and 2 n - 1 - (G + a G + q), n = (M + 2) G); and a precomputed table gives the same update as the
    one made inside."""
    from torchmotion.functional.phase_filter_table import scan_table

    table, offset = mean_table()
    G, D = table.shape[0] // 2, 2
    scan = scan_table(table, 2)
    n = 4 * G
    assert scan.shape == (2 * n, D + 3)
    assert torch.all(scan[:G] == 0) and torch.all(scan[3 * G : n] == 0)
    torch.testing.assert_close(scan[n:], scan[:n].flip(0), rtol=0, atol=0)
    g = torch.Generator().manual_seed(2)
    z = 20 * torch.randn(D, generator=g, dtype=torch.float64)
    r, pc, h, v_prior = 2.0, 0.01, 1.0 / (G - 1) / 0.6, 1.1
    for a in range(2):
        rows = table[a * G : (a + 1) * G]
        k = torch.arange(G, dtype=torch.float64)
        direct = r * (v_prior - k * h) + pc * (rows[:, D : 2 * D] * (z - rows[:, :D])).sum(-1)
        u = torch.cat([pc * z, torch.tensor([pc, r * h, 0.0], dtype=torch.float64)])
        nodes = scan[G + a * G : G + (a + 1) * G]
        torch.testing.assert_close(nodes @ u + r * v_prior, direct, rtol=1e-12, atol=1e-10)
        ends = nodes[:, -1]
        assert ends[0] == 1 and ends[-1] == -1 and torch.all(ends[1:-1] == 0)
    v, P, t, z, T, r = random_filters()
    inside = iekf_phase_update_table(v, P, t, z, table, offset, T, r, 1e-3)
    given = iekf_phase_update_table(v, P, t, z, table, offset, T, r, 1e-3, scan=scan)
    assert torch.equal(inside.speed, given.speed) and torch.equal(inside.variance, given.variance)
    # the table made inside follows the table, also once it is modified in place
    other = table.clone()
    iekf_phase_update_table(v, P, t, z, other, offset, T, r, 1e-3)
    other[:, 2:4] *= 1.5
    again = iekf_phase_update_table(v, P, t, z, other, offset, T, r, 1e-3)
    fresh = iekf_phase_update_table(v, P, t, z, other, offset, T, r, 1e-3, scan=scan_table(other, 2))
    assert torch.equal(again.speed, fresh.speed) and not torch.equal(again.speed, inside.speed)


@pytest.mark.parametrize("max_iter", [1, 2, 3])
def test_table_update_of_a_batch_is_that_of_each_filter(max_iter):
    """The later passes take only the filters left (gathered, and fewer again before the third): every filter
    of the batch gets what it gets alone, with the same number of passes (window 1: filters needing 1 to 3)."""
    v, P, t, z, T, r = random_filters(n=60, seed=5)
    v[:6] = torch.tensor([0.3, 1.7], dtype=v.dtype)  # priors far from the fixed point: the wider passes
    table, offset = mean_table()
    batch = iekf_phase_update_table(v, P, t, z, table, offset, T, r, 1e-3, window=1, max_iter=max_iter)
    passes = []
    for i in range(len(v)):
        one = iekf_phase_update_table(v[i:i + 1], P[i:i + 1], t[i:i + 1], z[i:i + 1], table, offset, T, r, 1e-3,
                                      window=1, max_iter=max_iter)
        torch.testing.assert_close(batch.speed[i:i + 1], one.speed, atol=1e-12, rtol=0)
        torch.testing.assert_close(batch.variance[i:i + 1], one.variance, atol=1e-12, rtol=0)
        passes.append(one.iterations)
    assert batch.iterations == max(passes)
    if max_iter == 3:  # every filter found its cell: the same nodes scanned in the same order as one wide window
        assert set(passes) == {1, 2, 3}
        wide = iekf_phase_update_table(v, P, t, z, table, offset, T, r, 1e-3, window=8)
        torch.testing.assert_close(batch.speed, wide.speed, atol=1e-12, rtol=0)


@pytest.mark.parametrize("G", [2, 3, 5, 16, 17, 40, 101, 134, 136])
def test_table_update_on_coarse_grids_finds_a_root_of_the_stationarity_condition(G):
    """Grids smaller than the search windows (17 nodes, then 136) are searched whole: no window reads past the scan
    table (G <= 135 raised IndexError, issue 18), and each filter's speed is a root of
    F(v) = r (v^- - v) + P c m'(s) . (z - m(s)) on the piecewise-linear table (|F| ~ 0), or a clipped end where
    F points outside (s = 1: F >= 0; s = 0: F <= 0). Priors far from the fixed point take the wider passes."""
    dtype = torch.float64
    v, P, t, z, T, r = random_filters(n=60, seed=7)
    v[:10], P[:10] = torch.tensor([0.2, 1.9], dtype=dtype), 2.0  # weak priors far from the data
    # data near the start under a prior at the end: the search runs down towards s = 0 (the window that overran)
    v[10:20], P[10:20], t[10:20] = 1.2, 2.0, 0.5  # (s = 0.4 under model 0)
    z[10:20] = toy_mean(torch.full((10, 2), 0.05, dtype=dtype))[0][:, 0]
    table, offset = mean_table(G)
    fn = table_mean(G)
    Q = 1e-3
    passes = []
    for window in (1, 8):
        out = iekf_phase_update_table(v, P, t, z, table, offset, T, r, Q, window=window)
        passes.append(out.iterations)
        c = t[:, None] / T
        s = (out.speed * c).clamp(0, 1)
        m, dm = fn(s)
        F = r * (v - out.speed) + (P + Q) * c * (dm * (z[:, None, :] - m)).sum(-1)
        top, bottom = s >= 1 - 1e-12, out.speed <= 0
        interior = ~top & ~bottom
        scale = r * v.abs() + (P + Q) * c * (dm * (z[:, None, :] - m)).abs().sum(-1)
        assert bool((F[interior].abs() <= 1e-9 * scale[interior]).all()), F[interior].abs().max()
        assert bool((F[top] >= -1e-9 * scale[top]).all()) and bool((F[bottom] <= 1e-9 * scale[bottom]).all())
        assert bool(torch.isfinite(out.variance).all()) and bool((out.variance > 0).all())
    if G > 17:
        assert max(passes) >= 2  # the wider passes ran
