"""Tests for neural_samm.irl.max_margin (Algorithm 1/3 step 7, Eq. 30-31, mixed policy).

Every number is checked against an independent computation: closed forms worked by hand, or
cvxpy problems written out here in the paper's own form.
"""

from __future__ import annotations

import math
import warnings

import cvxpy as cp
import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from neural_samm.irl.max_margin import (
    MarginStep,
    max_margin_step,
    mixture_weights,
    projection_step,
)

SOLVERS = ("clarabel", "nnls")
F64 = torch.float64


def t64(x) -> torch.Tensor:
    return torch.tensor(x, dtype=F64)


def paper_qp(mu_e: np.ndarray, mus: np.ndarray) -> tuple[np.ndarray, float]:
    """Step 7 exactly as written: max t s.t. w.(mu_E - mu_j) >= t, ||w|| <= 1 (default CLARABEL)."""
    w = cp.Variable(mu_e.shape[0])
    t = cp.Variable()
    prob = cp.Problem(cp.Maximize(t), [(mu_e[None, :] - mus) @ w >= t, cp.norm(w, 2) <= 1])
    prob.solve(solver=cp.CLARABEL)
    assert prob.status == cp.OPTIMAL
    return np.asarray(w.value), float(t.value)


def hull_qp(mu_e: np.ndarray, mus: np.ndarray) -> tuple[np.ndarray, float]:
    """min ||mu_E - mus^T lam||^2 over the simplex, by cvxpy (CLARABEL, tight tolerances)."""
    lam = cp.Variable(mus.shape[0])
    prob = cp.Problem(cp.Minimize(cp.sum_squares(mu_e - mus.T @ lam)),
                      [lam >= 0, cp.sum(lam) == 1])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12)
    assert prob.status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE)
    lv = np.asarray(lam.value)
    return lv, float(np.linalg.norm(mu_e - mus.T @ lv))


def outside_case(rng: np.random.Generator, n: int, k: int, min_margin: float = 1e-2):
    """mus in [0, 1]^k and an expert outside their hull by at least ``min_margin``."""
    while True:
        mus = rng.random((n, k))
        mu_e = mus.mean(0) + rng.normal(scale=1.0, size=k)
        _, dist = hull_qp(mu_e, mus)
        if dist > min_margin:
            return mu_e, mus


def check_constraints(step: MarginStep, mu_e: np.ndarray, mus: np.ndarray) -> None:
    w = step.w.numpy()
    assert np.all((mu_e[None, :] - mus) @ w >= step.margin - 1e-7)
    assert np.linalg.norm(w) <= 1 + 1e-9


# ---------------------------------------------------------------------------------------------
# n == 1: closed form


@pytest.mark.parametrize("seed", range(5))
def test_single_mu_closed_form_matches_cvxpy(seed):
    rng = np.random.default_rng(seed)
    k = int(rng.integers(1, 7))
    mu_e, mu0 = rng.normal(size=k), rng.normal(size=(1, k))
    w_ref, t_ref = paper_qp(mu_e, mu0)
    d = mu_e - mu0[0]
    for solver in SOLVERS:
        step = max_margin_step(t64(mu_e), t64(mu0), solver=solver)
        assert step.solver == "closed_form" and not step.converged
        assert step.w.dtype == F64 and step.w.shape == (k,)
        np.testing.assert_allclose(step.w.numpy(), d / np.linalg.norm(d), atol=1e-12)
        np.testing.assert_allclose(step.w.numpy(), w_ref, atol=1e-6)
        assert step.margin == pytest.approx(t_ref, rel=1e-7)
        assert step.margin == pytest.approx(float(np.linalg.norm(d)), rel=1e-14)
        np.testing.assert_array_equal(step.mixture.numpy(), [1.0])


def test_single_mu_equal_to_expert_is_converged():
    step = max_margin_step(t64([0.3, 0.7]), t64([[0.3, 0.7]]))
    assert step.converged and step.w is None and step.margin == 0.0
    np.testing.assert_array_equal(step.mixture.numpy(), [1.0])


# ---------------------------------------------------------------------------------------------
# n >= 2: clarabel vs nnls vs the paper's program


def test_random_cases_solvers_agree_and_match_paper_program():
    rng = np.random.default_rng(1234)
    for _ in range(25):
        n, k = int(rng.integers(2, 9)), int(rng.integers(2, 7))
        mu_e, mus = outside_case(rng, n, k)
        ref = max_margin_step(t64(mu_e), t64(mus), solver="clarabel")
        fast = max_margin_step(t64(mu_e), t64(mus), solver="nnls")
        assert (ref.solver, fast.solver) == ("clarabel", "nnls")
        assert not ref.converged and not fast.converged
        np.testing.assert_allclose(fast.w.numpy(), ref.w.numpy(), atol=1e-6)
        assert fast.margin == pytest.approx(ref.margin, rel=1e-7)
        np.testing.assert_allclose(fast.mixture.numpy(), ref.mixture.numpy(), atol=1e-6)
        for step in (ref, fast):
            check_constraints(step, mu_e, mus)
        # The program of step 7 as written, with default solver settings: same optimum. Its w
        # is only accurate to ~sqrt(gap) because the objective is flat in w near the optimum.
        w_paper, t_paper = paper_qp(mu_e, mus)
        assert fast.margin == pytest.approx(t_paper, rel=1e-6)
        np.testing.assert_allclose(fast.w.numpy(), w_paper, atol=1e-3)


@pytest.mark.parametrize("solver", SOLVERS)
def test_hand_worked_2d_example(solver):
    # G rows (1, 0), (0, 1): w1 >= t, w2 >= t, ||w|| <= 1  =>  w = (1, 1)/sqrt2, t = 1/sqrt2.
    # Closest hull point of the segment (0,1)-(1,0) to (1,1) is its midpoint.
    step = max_margin_step(t64([1.0, 1.0]), t64([[0.0, 1.0], [1.0, 0.0]]), solver=solver)
    assert not step.converged and step.solver == solver
    np.testing.assert_allclose(step.w.numpy(), [2**-0.5, 2**-0.5], atol=1e-8)
    assert step.margin == pytest.approx(2**-0.5, rel=1e-9)
    np.testing.assert_allclose(step.mixture.numpy(), [0.5, 0.5], atol=1e-8)


@pytest.mark.parametrize("solver", SOLVERS)
def test_hand_worked_inactive_mu_gets_zero_weight(solver):
    # Adding mu_2 = (0, 0) (margin w.(1,1) = sqrt2 > t) changes nothing.
    step = max_margin_step(t64([1.0, 1.0]), t64([[0.0, 1.0], [1.0, 0.0], [0.0, 0.0]]),
                           solver=solver)
    np.testing.assert_allclose(step.w.numpy(), [2**-0.5, 2**-0.5], atol=1e-8)
    assert step.margin == pytest.approx(2**-0.5, rel=1e-9)
    np.testing.assert_allclose(step.mixture.numpy(), [0.5, 0.5, 0.0], atol=1e-8)


UNIT_SQUARE = [[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]


@pytest.mark.parametrize("solver", SOLVERS)
def test_hand_worked_closest_point_on_an_edge(solver):
    # mu_E = (2, 0.5): closest point of the unit square is (1, 0.5), the midpoint of the edge
    # (1,0)-(1,1). So w = (1, 0), t = 1, lambda = (0, 1/2, 1/2, 0).
    step = max_margin_step(t64([2.0, 0.5]), t64(UNIT_SQUARE), solver=solver)
    np.testing.assert_allclose(step.w.numpy(), [1.0, 0.0], atol=1e-8)
    assert step.margin == pytest.approx(1.0, rel=1e-9)
    np.testing.assert_allclose(step.mixture.numpy(), [0.0, 0.5, 0.5, 0.0], atol=1e-8)


@pytest.mark.parametrize("solver", SOLVERS)
def test_hand_worked_single_active_vertex(solver):
    # mu_E = (2, -1): closest point is the vertex (1, 0); w = (1, -1)/sqrt2, t = sqrt2; the
    # other vertices have margins 3/sqrt2, 3/sqrt2, 4/sqrt2 > t.
    step = max_margin_step(t64([2.0, -1.0]), t64(UNIT_SQUARE), solver=solver)
    np.testing.assert_allclose(step.w.numpy(), [2**-0.5, -(2**-0.5)], atol=1e-8)
    assert step.margin == pytest.approx(2**0.5, rel=1e-9)
    np.testing.assert_allclose(step.mixture.numpy(), [0.0, 1.0, 0.0, 0.0], atol=1e-8)


@pytest.mark.parametrize(("solver", "atol"), [("nnls", 1e-12), ("clarabel", 1e-4)])
def test_hand_worked_degenerate_tight_constraint(solver, atol):
    # mu_E = (2, 0): w = (1, 0), t = 1, all weight on (1, 0), but (1, 1) is also tight with a
    # zero multiplier. Interior-point methods converge like sqrt(gap) on such problems, which
    # is why CLARABEL's w gets a looser tolerance here; the active-set NNLS is exact.
    step = max_margin_step(t64([2.0, 0.0]), t64(UNIT_SQUARE), solver=solver)
    np.testing.assert_allclose(step.w.numpy(), [1.0, 0.0], atol=atol)
    assert step.margin == pytest.approx(1.0, rel=1e-8)
    np.testing.assert_allclose(step.mixture.numpy(), [0.0, 1.0, 0.0, 0.0], atol=atol)


@pytest.mark.parametrize("solver", SOLVERS)
def test_mixture_is_closest_hull_point_and_margin_is_its_distance(solver):
    rng = np.random.default_rng(7)
    for _ in range(6):
        n, k = int(rng.integers(3, 9)), int(rng.integers(2, 6))
        mu_e, mus = outside_case(rng, n, k)
        step = max_margin_step(t64(mu_e), t64(mus), solver=solver)
        lam = step.mixture.numpy()
        lam_ref, dist_ref = hull_qp(mu_e, mus)
        np.testing.assert_allclose(lam, lam_ref, atol=1e-6)
        np.testing.assert_allclose(lam, mixture_weights(t64(mu_e), t64(mus)).numpy(), atol=1e-6)
        closest = mus.T @ lam
        assert float(np.linalg.norm(mu_e - closest)) == pytest.approx(step.margin, rel=1e-7)
        assert step.margin == pytest.approx(dist_ref, rel=1e-6)
        # w points from the closest hull point to mu_E; weight only on tight constraints.
        np.testing.assert_allclose(step.w.numpy(), (mu_e - closest) / step.margin, atol=1e-6)
        gaps = (mu_e[None, :] - mus) @ step.w.numpy()
        assert np.all(gaps[lam > 1e-6] == pytest.approx(step.margin, abs=1e-7))


# ---------------------------------------------------------------------------------------------
# Degenerate: expert inside the hull / on a vertex


@pytest.mark.parametrize("solver", SOLVERS)
def test_expert_strictly_inside_hull_converges_with_no_w(solver):
    rng = np.random.default_rng(3)
    mus = rng.random((7, 3))
    lam_true = rng.dirichlet(np.ones(7))
    mu_e = mus.T @ lam_true  # a strict convex combination: strictly inside (generic mus)
    step = max_margin_step(t64(mu_e), t64(mus), solver=solver)
    assert step.converged and step.w is None
    assert 0.0 <= step.margin < 1e-6
    lam = step.mixture.numpy()
    assert np.all(lam >= 0) and lam.sum() == pytest.approx(1.0, abs=1e-12)
    assert float(np.linalg.norm(mus.T @ lam - mu_e)) < 1e-6


@pytest.mark.parametrize("solver", SOLVERS)
def test_triangle_centroid_converges(solver):
    mus = [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]]
    step = max_margin_step(t64([1 / 3, 1 / 3]), t64(mus), solver=solver)
    assert step.converged and step.w is None and step.margin < 1e-6
    np.testing.assert_allclose(step.mixture.numpy(), [1 / 3, 1 / 3, 1 / 3], atol=1e-6)


@pytest.mark.parametrize("solver", SOLVERS)
def test_expert_on_a_vertex_converges(solver):
    rng = np.random.default_rng(11)
    mus = rng.random((5, 3))
    step = max_margin_step(t64(mus[2]), t64(mus), solver=solver)
    assert step.converged and step.w is None and step.margin < 1e-6
    assert float(np.linalg.norm(mus.T @ step.mixture.numpy() - mus[2])) < 1e-6


@pytest.mark.parametrize("solver", SOLVERS)
def test_all_mus_equal_expert(solver):
    step = max_margin_step(t64([0.2, 0.4]), t64([[0.2, 0.4]] * 3), solver=solver)
    assert step.converged and step.w is None and step.margin == 0.0
    assert float(step.mixture.sum()) == pytest.approx(1.0)


@pytest.mark.parametrize("solver", SOLVERS)
def test_tolerance_decides_convergence(solver):
    # Distance from (1 + eps, 0) to the segment (0,0)-(1,0) is eps.
    mus = t64([[0.0, 0.0], [1.0, 0.0]])
    near = max_margin_step(t64([1.0 + 1e-4, 0.0]), mus, solver=solver, tol=1e-3)
    assert near.converged and near.w is None and near.margin == pytest.approx(1e-4, rel=1e-4)
    far = max_margin_step(t64([1.0 + 1e-4, 0.0]), mus, solver=solver, tol=1e-5)
    assert not far.converged and far.margin == pytest.approx(1e-4, rel=1e-4)
    np.testing.assert_allclose(far.w.numpy(), [1.0, 0.0], atol=1e-6)


# ---------------------------------------------------------------------------------------------
# Projection variant (Eq. 30-31)


def test_projection_hand_worked():
    # theta = (1,1).(2,0) / 4 = 1/2; mu_bar = (1, 0); w = (0, 1).
    w, mu_bar, theta = projection_step(t64([1.0, 1.0]), t64([0.0, 0.0]), t64([2.0, 0.0]))
    assert theta == pytest.approx(0.5, abs=1e-15)
    np.testing.assert_allclose(mu_bar.numpy(), [1.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(w.numpy(), [0.0, 1.0], atol=1e-15)
    assert w.dtype == F64 and mu_bar.dtype == F64


def test_projection_theta_clipped_at_one():
    # Unclipped theta = (3,1).(1,0) / 1 = 3  ->  1: mu_bar = mu_new, w = mu_E - mu_new.
    w, mu_bar, theta = projection_step(t64([3.0, 1.0]), t64([0.0, 0.0]), t64([1.0, 0.0]))
    assert theta == 1.0
    np.testing.assert_allclose(mu_bar.numpy(), [1.0, 0.0], atol=1e-15)
    np.testing.assert_allclose(w.numpy(), [2.0, 1.0], atol=1e-15)


def test_projection_theta_clipped_at_zero():
    # Unclipped theta = (1,1).(-1,0) / 1 = -1  ->  0: mu_bar stays, w = mu_E - mu_bar_prev.
    w, mu_bar, theta = projection_step(t64([1.0, 1.0]), t64([0.5, 0.0]), t64([-0.5, 0.0]))
    assert theta == 0.0
    np.testing.assert_allclose(mu_bar.numpy(), [0.5, 0.0], atol=1e-15)
    np.testing.assert_allclose(w.numpy(), [0.5, 1.0], atol=1e-15)


def test_projection_degenerate_step_gives_theta_zero():
    w, mu_bar, theta = projection_step(t64([1.0, 2.0]), t64([0.3, 0.3]), t64([0.3, 0.3]))
    assert theta == 0.0
    np.testing.assert_array_equal(mu_bar.numpy(), [0.3, 0.3])
    np.testing.assert_allclose(w.numpy(), [0.7, 1.7], atol=1e-15)


def test_projection_random_is_closest_point_of_segment():
    rng = np.random.default_rng(5)
    for _ in range(20):
        k = int(rng.integers(2, 6))
        mu_e, a, b = rng.normal(size=k), rng.normal(size=k), rng.normal(size=k)
        w, mu_bar, theta = projection_step(t64(mu_e), t64(a), t64(b))
        assert 0.0 <= theta <= 1.0
        np.testing.assert_allclose(mu_bar.numpy(), a + theta * (b - a), atol=1e-12)
        np.testing.assert_allclose(w.numpy(), mu_e - mu_bar.numpy(), atol=1e-12)
        # Closest point of the segment, by cvxpy.
        s = cp.Variable()
        prob = cp.Problem(cp.Minimize(cp.sum_squares(mu_e - (a + s * (b - a)))), [s >= 0, s <= 1])
        prob.solve(solver=cp.CLARABEL)
        assert theta == pytest.approx(float(s.value), abs=1e-6)
        # Unclipped theta (Eq. 31) when it is inside [0, 1].
        raw = float((mu_e - a) @ (b - a) / ((b - a) @ (b - a)))
        if 0.0 < raw < 1.0:
            assert theta == pytest.approx(raw, rel=1e-12)


# ---------------------------------------------------------------------------------------------
# mixture_weights


def test_mixture_weights_matches_cvxpy_qp():
    rng = np.random.default_rng(21)
    for _ in range(15):
        n, k = int(rng.integers(2, 9)), int(rng.integers(2, 6))
        mus = rng.random((n, k))
        mu_e = mus.mean(0) + rng.normal(scale=0.7, size=k)  # inside or outside the hull
        lam = mixture_weights(t64(mu_e), t64(mus))
        assert lam.dtype == F64 and lam.shape == (n,)
        lam_np = lam.numpy()
        assert np.all(lam_np >= 0) and lam_np.sum() == pytest.approx(1.0, abs=1e-12)
        lam_ref, dist_ref = hull_qp(mu_e, mus)
        dist = float(np.linalg.norm(mu_e - mus.T @ lam_np))
        assert dist <= dist_ref + 1e-9 and dist == pytest.approx(dist_ref, abs=1e-7)
        if dist_ref > 1e-3 and n <= k + 1:  # lambda is unique: compare it too
            np.testing.assert_allclose(lam_np, lam_ref, atol=1e-6)


def test_mixture_weights_expert_equal_to_a_mu():
    rng = np.random.default_rng(2)
    mus = rng.random((6, 3))
    lam = mixture_weights(t64(mus[4]), t64(mus))
    np.testing.assert_array_equal(lam.numpy(), [0, 0, 0, 0, 1, 0])
    # The same for a vertex up to rounding (no exact match): the NNLS path.
    lam = mixture_weights(t64(mus[1] + 1e-13), t64(mus))
    np.testing.assert_allclose(lam.numpy(), [0, 1, 0, 0, 0, 0], atol=1e-9)


def test_mixture_weights_hand_worked():
    # Closest point of the segment (0,0)-(2,0) to (0.5, 3) is (0.5, 0): lambda = (3/4, 1/4).
    lam = mixture_weights(t64([0.5, 3.0]), t64([[0.0, 0.0], [2.0, 0.0]]))
    np.testing.assert_allclose(lam.numpy(), [0.75, 0.25], atol=1e-12)


# ---------------------------------------------------------------------------------------------
# Property: margin = distance to the hull <= distance to any point of the hull


@settings(max_examples=40, deadline=None)
@given(
    n=st.integers(2, 6),
    k=st.integers(2, 5),
    seed=st.integers(0, 2**31 - 1),
)
def test_property_margin_is_weak_dual_bound(n, k, seed):
    rng = np.random.default_rng(seed)
    mus = rng.normal(size=(n, k))
    mu_e = rng.normal(scale=2.0, size=k)
    step = max_margin_step(t64(mu_e), t64(mus), solver="nnls")
    # Weak duality: every convex combination is at least `margin` away from mu_E.
    for lam in rng.dirichlet(np.ones(n), size=20):
        assert float(np.linalg.norm(mu_e - mus.T @ lam)) >= step.margin - 1e-9
    for j in range(n):
        assert float(np.linalg.norm(mu_e - mus[j])) >= step.margin - 1e-9
    if not step.converged:  # and the returned w attains it
        gaps = (mu_e[None, :] - mus) @ step.w.numpy()
        assert float(gaps.min()) == pytest.approx(step.margin, rel=1e-9, abs=1e-12)
        assert float(np.linalg.norm(step.w.numpy())) == pytest.approx(1.0, rel=1e-12)


# ---------------------------------------------------------------------------------------------
# Bad input


@pytest.mark.parametrize("fn", [max_margin_step, mixture_weights])
def test_empty_learner_mus_raises(fn):
    with pytest.raises(ValueError, match=r"learner_mus.*empty"):
        fn(t64([1.0, 2.0]), torch.empty(0, 2, dtype=F64))
    with pytest.raises(ValueError, match=r"learner_mus.*empty"):
        fn(t64([1.0, 2.0]), [])


@pytest.mark.parametrize("fn", [max_margin_step, mixture_weights])
def test_shape_mismatch_raises_naming_shapes(fn):
    with pytest.raises(ValueError, match=r"learner_mus has shape \(2, 3\).*expert_mu.*\(2,\)"):
        fn(t64([1.0, 2.0]), torch.zeros(2, 3, dtype=F64))
    with pytest.raises(ValueError, match="learner_mus must be a 2-D"):
        fn(t64([1.0, 2.0]), torch.zeros(2, dtype=F64))
    with pytest.raises(ValueError, match="expert_mu must be a non-empty 1-D"):
        fn(torch.zeros(1, 2, dtype=F64), torch.zeros(2, 2, dtype=F64))


@pytest.mark.parametrize("fn", [max_margin_step, mixture_weights])
def test_non_finite_raises(fn):
    with pytest.raises(ValueError, match="expert_mu contains non-finite"):
        fn(t64([math.nan, 2.0]), torch.zeros(2, 2, dtype=F64))
    with pytest.raises(ValueError, match="learner_mus contains non-finite"):
        fn(t64([1.0, 2.0]), t64([[0.0, math.inf], [0.0, 0.0]]))


def test_bad_options_raise():
    e, m = t64([1.0, 2.0]), torch.zeros(2, 2, dtype=F64)
    with pytest.raises(ValueError, match="solver"):
        max_margin_step(e, m, solver="ecos")
    with pytest.raises(ValueError, match="tol"):
        max_margin_step(e, m, tol=-1.0)
    with pytest.raises(ValueError, match="tol"):
        max_margin_step(e, m, tol=math.nan)


def test_projection_bad_input_raises():
    with pytest.raises(ValueError, match=r"mu_new has shape \(3,\).*expert_mu.*\(2,\)"):
        projection_step(t64([1.0, 2.0]), t64([0.0, 0.0]), t64([0.0, 0.0, 0.0]))
    with pytest.raises(ValueError, match="mu_bar_prev contains non-finite"):
        projection_step(t64([1.0, 2.0]), t64([math.nan, 0.0]), t64([0.0, 0.0]))


def test_float32_input_is_converted():
    step = max_margin_step(torch.tensor([1.0, 1.0]), torch.tensor([[0.0, 1.0], [1.0, 0.0]]),
                           solver="nnls")
    assert step.w.dtype == F64 and step.mixture.dtype == F64
    assert step.margin == pytest.approx(2**-0.5, rel=1e-7)


def test_clarabel_without_cvxpy_says_how_to_install_it(monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "cvxpy", None)  # import cvxpy now raises ImportError
    mu_e, mus = outside_case(np.random.default_rng(0), 3, 2)
    with pytest.raises(ImportError, match=r"neural-samm\[cvxpy\]"):
        max_margin_step(t64(mu_e), t64(mus), solver="clarabel")
    assert max_margin_step(t64(mu_e), t64(mus), solver="nnls").solver == "nnls"  # scipy only
