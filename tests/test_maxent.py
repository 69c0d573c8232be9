"""Soft value iteration and (SA-)MCE IRL against independent computations: a dense numpy
soft Bellman oracle, the entropy-regularised policy value (a dense linear solve), the
T -> 0 limit (value iteration) and recovery of a known reward."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.special import logsumexp

from neural_samm.irl.maxent import mce_irl, sa_mce_irl
from neural_samm.rl import value_iteration
from neural_samm.rl.soft import soft_value_iteration
from neural_samm.samdp import TabularSAMDP, feature_expectations
from neural_samm.samdp.operators import policy_evaluation_dense

S, A, K = 6, 3, 3


def _problem(seed: int, everything_shown: bool = False):
    rng = np.random.default_rng(seed)
    P = rng.random((S, A, S)) ** 3
    P /= P.sum(-1, keepdims=True)
    init = rng.random(S)
    init /= init.sum()
    sets = [list(range(S)) for _ in range(S)] if everything_shown else None
    model = TabularSAMDP.from_dense(P, init, 0.8, sets)
    phi = torch.as_tensor(rng.random((S, K)))
    return model, P, phi, rng


def _oracle(P, r, gamma, T):
    """Dense soft Bellman fixed point, iterated in numpy to machine precision."""
    v = np.zeros(S)
    for _ in range(5000):
        q = r[:, None] + gamma * P @ v
        v = T * logsumexp(q / T, axis=1)
    q = r[:, None] + gamma * P @ v
    return v, np.exp((q - v[:, None]) / T)


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("T", [0.3, 1.0, 4.0])
@pytest.mark.parametrize("solver", ["iteration", "newton"])
def test_soft_value_iteration_matches_a_dense_oracle_and_the_entropy_value(seed, T, solver):
    model, P, _phi, rng = _problem(seed)
    r = torch.as_tensor(rng.normal(size=S))
    soft = soft_value_iteration(model, r, temperature=T, solver=solver)
    v, pi = _oracle(P, r.numpy(), 0.8, T)
    assert np.allclose(soft.values.numpy(), v, atol=1e-8)
    assert np.allclose(soft.policy.numpy(), pi, atol=1e-8)
    # V is the value of pi on R(s) + T H(pi(. | s)), by a dense linear solve
    entropy = -(soft.policy * soft.policy.log()).sum(1)
    dense = policy_evaluation_dense(model, soft.policy, r + T * entropy)
    assert torch.allclose(dense.v, soft.values, atol=1e-8)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_newton_and_sweeps_agree_with_terminals_an_adversary_and_a_warm_start(seed):
    """The two solvers of the soft fixed point on a grid with a terminal goal and the
    uniform adversary (believed reward), from the default start and from a far warm start;
    Newton needs a handful of steps where the sweeps need hundreds."""
    from neural_samm.adversaries import make_adversary
    from neural_samm.samdp import GridWorld

    grid = GridWorld(rows=4, cols=5, goal=(3, 4), danger=((1, 1), (2, 3)), slip=0.1,
                     initial=((0, 0, 0.5), (3, 0, 0.5)), terminal_goal=True)
    samdp = grid.build()
    kernel = make_adversary("uniform").attack(samdp)
    rng = np.random.default_rng(seed)
    r = torch.as_tensor(rng.normal(size=samdp.num_states))
    ref = soft_value_iteration(samdp, r, kernel, solver="iteration")
    for init in (None, torch.as_tensor(rng.normal(scale=30.0, size=samdp.num_states))):
        new = soft_value_iteration(samdp, r, kernel, solver="newton", init=init)
        assert torch.allclose(new.values, ref.values, atol=1e-9, rtol=0)
        assert torch.allclose(new.policy, ref.policy, atol=1e-9, rtol=0)
        assert torch.allclose(new.values_under_attack, ref.values_under_attack, atol=1e-8)
        assert new.iterations < 20 < ref.iterations
    assert soft_value_iteration(samdp, r, kernel, value_under_attack=False
                                ).values_under_attack is None


def test_soft_values_approach_value_iteration_as_the_temperature_falls():
    model, _, _, rng = _problem(3)
    r = torch.as_tensor(rng.normal(size=S))
    hard = value_iteration(model, r).values
    for T in (0.1, 0.01):
        soft = soft_value_iteration(model, r, temperature=T).values
        gap = (soft - hard).abs().max()
        assert 0 <= float((soft - hard).min()) + 1e-12  # soft >= hard: entropy is >= 0
        assert gap <= T * math.log(A) / (1 - 0.8) + 1e-9


def test_under_an_adversary_the_soft_expert_is_fed_shown_states():
    model, P, _phi, rng = _problem(4, everything_shown=True)
    nu = torch.as_tensor(rng.random((S, S)))
    nu /= nu.sum(1, keepdim=True)
    r = torch.as_tensor(rng.normal(size=S))
    soft = soft_value_iteration(model, r, nu, temperature=0.5, reward_on="believed")
    # it plans on R_nu(s) = sum_o nu(o|s) R(o) ...
    _v, pi = _oracle(P, (nu @ r).numpy(), 0.8, 0.5)
    assert np.allclose(soft.policy.numpy(), pi, atol=1e-8)
    # ... and acts on shown states: V = (I - gamma P_{pi o nu})^-1 R_nu, assembled densely
    joint = torch.einsum("so,oa,sat->st", nu, soft.policy, torch.as_tensor(P))
    expected = torch.linalg.solve(torch.eye(S, dtype=torch.float64) - 0.8 * joint, nu @ r)
    assert torch.allclose(soft.values_under_attack, expected, atol=1e-8)


def _soft_expert(seed):
    """A random problem, a random true w*, its clean soft expert and mu_E (Eq. 10)."""
    model, _, phi, rng = _problem(seed)
    w_star = torch.as_tensor(rng.normal(size=K))
    expert = soft_value_iteration(model, phi @ w_star).policy
    return model, phi, w_star, expert, feature_expectations(model, expert, phi).actual


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_mce_irl_recovers_the_soft_experts_reward(seed):
    model, phi, w_star, expert, mu_E = _soft_expert(seed)
    res = mce_irl(model, phi, mu_E, iterations=100, tol=1e-6)
    assert res.converged and res.iterations < 60, res.gaps[-5:]
    assert (res.policy - expert).abs().max() < 1e-5
    # w -> mu is injective here (random features): the reward itself comes back
    assert torch.allclose(res.w, w_star, atol=1e-2), (res.w, w_star)
    adam = mce_irl(model, phi, mu_E, optimizer="adam", lr=0.2, iterations=300)
    assert adam.gaps[-1] < 0.05 * adam.gaps[0]  # first order: slower on this conditioning


@pytest.mark.parametrize("seed", [5, 6, 7])
def test_sa_mce_matches_the_believed_expectations_of_a_soft_expert_under_attack(seed):
    model, _, phi, rng = _problem(seed, everything_shown=True)
    nu = torch.as_tensor(rng.random((S, S)))
    nu = 0.6 * torch.eye(S, dtype=torch.float64) + 0.4 * nu / nu.sum(1, keepdim=True)
    w_star = torch.as_tensor(rng.normal(size=K))
    expert = soft_value_iteration(model, phi @ w_star, nu).policy
    shown_mu = feature_expectations(model, expert, phi, nu).believed
    robust = sa_mce_irl(model, phi, shown_mu, nu, lr=0.1, iterations=300)
    assert robust.gaps[-1] < 0.02 * robust.gaps[0], robust.gaps[-3:]
    # the gap is that of w's own soft expert fed shown states, recomputed independently
    again = soft_value_iteration(model, phi @ robust.w, nu).policy
    mu = feature_expectations(model, again, phi, nu).believed
    assert float((shown_mu - mu).norm()) == pytest.approx(robust.gaps[-1], rel=1e-6)
    assert torch.allclose(again, robust.policy)


def test_bad_arguments_are_refused():
    model, _, phi, _ = _problem(0)
    mu = torch.zeros(K, dtype=torch.float64)
    with pytest.raises(ValueError, match="temperature must be"):
        soft_value_iteration(model, torch.zeros(S), temperature=0.0)
    with pytest.raises(ValueError, match="optimizer must be one of adam, lbfgs"):
        mce_irl(model, phi, mu, optimizer="sgd")
    with pytest.raises(ValueError, match="expert_mu"):
        mce_irl(model, phi, torch.zeros(K + 1))
    with pytest.raises(ValueError, match="finite"):
        mce_irl(model, phi, torch.full((K,), float("nan")))


@pytest.mark.parametrize("seed", [8, 9])
def test_the_irl_result_of_a_maxent_run_replays_its_steps(seed):
    model, phi, _, expert, mu_E = _soft_expert(seed)
    res = mce_irl(model, phi, mu_E, iterations=40, tol=1e-9)
    out = res.as_irl_result(mu_E)
    assert out.iterations == res.iterations and out.select == "last"
    assert torch.equal(out.w, res.w) and torch.equal(out.policy, res.policy)
    # every iterate's distance is the recorded gap, and the start is w = 0 (uniform policy)
    assert [it.distance for it in out.history[1:]] == pytest.approx(list(res.gaps), rel=1e-9)
    uniform = feature_expectations(model, torch.full_like(expert, 1 / expert.shape[1]),
                                   phi).actual
    assert torch.allclose(out.history[0].believed_mu, uniform)
    assert out.final_distance == pytest.approx(res.gaps[-1])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_irl_job_runs_the_maxent_methods(tmp_path, seed):
    import json

    from neural_samm.cli import main

    got = {}
    for method in ("mce", "sa_mce"):
        out = tmp_path / method
        assert main(["irl", f"irl.method={method}", "irl.mce_steps=40", f"seed={seed}",
                     "--out", str(out), "--quiet"]) == 0
        got[method] = json.loads((out / "metrics.json").read_text())
        history = json.loads((out / "history.json").read_text())
        assert len(history) == got[method]["iterations"] + 1
        assert history[-1]["distance"] == pytest.approx(got[method]["feature_gap"])
    # the clean soft expert reads the believed mu~_E as if actual; SA-MCE feeds it shown
    # states: on the paper grid under the uniform adversary the second recovers the reward
    assert got["sa_mce"]["scc"] > got["mce"]["scc"] + 0.3


# ---------------------------------------------------------------- Deep MaxEnt (visitation gradient)


def _paper_problem(adversary: str = "uniform"):
    from neural_samm.adversaries import make_adversary
    from neural_samm.features import PaperGridFeatures, feature_table
    from neural_samm.irl.neural import shown_occupancy
    from neural_samm.samdp import paper_grid

    grid = paper_grid()
    m = grid.build()
    phi = feature_table(PaperGridFeatures(grid), grid)
    reward = phi @ torch.tensor([0.68, 0.34, 0.34, -0.51, -0.17], dtype=torch.float64)
    nu = make_adversary(adversary).attack(m)
    expert = soft_value_iteration(m, reward, nu, reward_on="believed")
    return grid, m, phi, nu, shown_occupancy(m, expert.policy, nu)


@pytest.mark.parametrize("believed", [True, False])
def test_deep_maxent_with_a_frozen_encoder_is_the_fixed_feature_loop(believed):
    """With nothing to train in the encoder (the paper's five), Deep MaxEnt's steps on w are
    SA-MCE's (believed) or MCE's (clean) with Adam: the same weights to 1e-8."""
    from neural_samm.features import PaperGridFeatures
    from neural_samm.irl.deep_maxent import deep_mce_irl

    grid, m, phi, nu, b_E = _paper_problem()
    five = PaperGridFeatures(grid)
    obs = grid.observe(torch.arange(m.num_states), five.obs_mode)
    deep, table = deep_mce_irl(m, five, obs, b_E, nu, believed=believed, iterations=60)
    if believed:
        ref = sa_mce_irl(m, phi, b_E @ phi, nu, optimizer="adam", iterations=60)
    else:
        ref = mce_irl(m, phi, b_E @ phi, optimizer="adam", iterations=60)
    assert torch.equal(table, phi)
    assert torch.allclose(deep.w, ref.w, atol=1e-8)
    assert deep.gaps[-1] == pytest.approx(ref.gaps[-1], abs=1e-8)


def test_deep_maxent_moves_the_encoder_down_the_visitation_gradient():
    """The encoder's first step (Adam: a fixed multiple of -lr * sign of the gradient)
    against a finite difference of the clean MaxEnt dual
    D(theta) = P0 . V_soft(r_theta) - b_E . r_theta, whose gradient is the visitation
    difference times dr/dtheta (Wulfmeier et al. 2015)."""
    import copy

    from neural_samm.features import make_features
    from neural_samm.irl.deep_maxent import deep_mce_irl

    grid, m, _, _, b_E = _paper_problem()
    enc = make_features("learned", grid, encoder="mlp", obs="coords", dim=3, seed=0,
                        hidden=(8,))
    obs = grid.observe(torch.arange(m.num_states), enc.obs_mode)
    start = copy.deepcopy(enc)
    lr = 1e-5
    # step 1 moves only w (r = phi . 0 has no gradient in theta); step 2 moves theta at w_1
    res, _ = deep_mce_irl(m, enc, obs, b_E, believed=False, iterations=2, encoder_lr=lr)
    w1 = res.ws[1]

    def dual(model) -> float:
        with torch.no_grad():
            r = model(obs).to(torch.float64) @ w1
        return float(m.initial @ soft_value_iteration(m, r, tol=1e-13).values - b_E @ r)

    checked = 0
    for (name, p0), p1 in zip(start.named_parameters(), enc.parameters(), strict=True):
        for idx in [tuple(int(i) for i in torch.nonzero(torch.ones_like(p0))[k])
                    for k in range(min(p0.numel(), 6))]:
            h = 1e-4
            plus, minus = copy.deepcopy(start), copy.deepcopy(start)
            with torch.no_grad():
                dict(plus.named_parameters())[name][idx] += h
                dict(minus.named_parameters())[name][idx] -= h
            slope = (dual(plus) - dual(minus)) / (2 * h)
            if abs(slope) < 1e-5:
                continue
            step = float((p1[idx] - p0[idx]).detach())
            # Adam's second step after a zero first gradient: lr * sqrt(1 + b2) / (1 + b1)
            # times the sign of the gradient (bias-corrected moments of a single gradient)
            factor = math.sqrt(1 + 0.999) / (1 + 0.9)
            # (float32 parameters: the step is resolved to about 1%)
            assert step == pytest.approx(-lr * factor * math.copysign(1.0, slope),
                                         rel=2e-2), name
            checked += 1
    assert checked >= 6


def test_the_irl_job_trains_the_encoder_with_sa_mce(tmp_path):
    """``features.joint`` with ``irl.method: sa_mce`` runs Deep MaxEnt: the recovered
    reward is read through the trained encoder (it differs from the untrained one's)."""
    import json

    from neural_samm.cli import main

    common = ["irl.method=sa_mce", "features.true_kind=paper_grid", "irl.mce_steps=30",
              "--quiet"]
    feats = "{kind: learned, encoder: mlp, obs: coords, dim: 4, pretrain: none, joint: %s}"
    for joint in ("true", "false"):
        assert main(["irl", "--out", str(tmp_path / joint), f"features={feats % joint}",
                     *common]) == 0
    trained, frozen = (json.loads((tmp_path / j / "metrics.json").read_text())
                       for j in ("true", "false"))
    assert trained["method"] == "sa_mce" and trained["iterations"] == 30
    assert trained["scc"] != frozen["scc"]


# ---------------------------------------------------------------- Newton's factorisations


def _grid_problem(n: int, seed: int = 0):
    from neural_samm.samdp import GridWorld

    grid = GridWorld(rows=n, cols=n, goal=(n - 1, n - 1), danger=((1, 1),), slip=0.1,
                     initial=((0, 0, 0.5), (n - 1, 0, 0.5)))
    m = grid.build()
    rng = np.random.default_rng(seed)
    return m, torch.as_tensor(rng.normal(size=m.num_states))


@pytest.mark.parametrize("n", [4, 22])  # a dense (16 states) and a sparse (484) Jacobian
def test_newton_reuses_factorisations_and_refines_the_occupancy_from_them(n):
    """Chord steps and a warm factorisation reach the sweeps' fixed point; the occupancy
    refined from the last factorisation is the dense direct solve's."""
    from neural_samm.samdp.operators import occupancy_dense

    m, r = _grid_problem(n)
    ref = soft_value_iteration(m, r, solver="iteration", tol=1e-13)
    cold = soft_value_iteration(m, r, solver="newton", tol=1e-13)
    assert cold.system is not None and cold.system.dense == (n == 4)
    assert torch.allclose(cold.values, ref.values, atol=1e-11, rtol=0)
    d = cold.system.occupancy(m, cold.policy)
    assert torch.allclose(d, occupancy_dense(m, cold.policy), atol=1e-11, rtol=0)
    # the next solve, of a nearby reward, from the last one's values and factorisation
    near = r + 0.05 * torch.as_tensor(np.random.default_rng(1).normal(size=m.num_states))
    warm = soft_value_iteration(m, near, solver="newton", tol=1e-13, init=cold.values,
                                system=cold.system)
    again = soft_value_iteration(m, near, solver="iteration", tol=1e-13)
    assert torch.allclose(warm.values, again.values, atol=1e-11, rtol=0)
    assert torch.allclose(warm.policy, again.policy, atol=1e-11, rtol=0)
    # a far policy's occupancy does not contract from this factorisation: None, not a guess
    far = torch.zeros_like(cold.policy)
    far[:, 0] = 1.0
    got = cold.system.occupancy(m, far)
    assert got is None or torch.allclose(got, occupancy_dense(m, far), atol=1e-9)
    other, _ = _grid_problem(n + 1)
    with pytest.raises(ValueError, match=r"system must be the SoftResult\.system"):
        soft_value_iteration(other, torch.zeros(other.num_states), system=cold.system)


def test_auto_hands_over_to_the_sweeps_when_the_factorisation_fills_in(monkeypatch):
    """On dynamics whose sparse LU fills in (here: a lowered limit), ``auto`` takes one
    Newton step, finishes with the sweeps, and a solve started from its system sweeps at
    once; the values are the sweeps' either way."""
    SOFT = __import__("neural_samm.rl.soft", fromlist=["x"])
    m, r = _grid_problem(22)
    monkeypatch.setattr(SOFT, "NEWTON_FILL_PER_STATE", 1)
    ref = soft_value_iteration(m, r, solver="iteration", tol=1e-13)
    auto = soft_value_iteration(m, r, tol=1e-13)
    assert auto.system is not None and auto.system.filled
    assert torch.allclose(auto.values, ref.values, atol=1e-11, rtol=0)
    again = soft_value_iteration(m, r, tol=1e-13, system=auto.system)
    assert again.system is auto.system and again.iterations > 100  # sweeps only
    assert torch.allclose(again.values, ref.values, atol=1e-11, rtol=0)


# ---------------------------------------------------------------- sampled expectations


def _paper_grid_case():
    from neural_samm.adversaries import make_adversary
    from neural_samm.features import PaperGridFeatures, feature_table
    from neural_samm.samdp import paper_grid

    grid = paper_grid()
    m = grid.build()
    phi = feature_table(PaperGridFeatures(grid), grid)
    w = torch.tensor([0.68, 0.34, 0.34, -0.51, -0.17], dtype=torch.float64)
    return m, phi, w, make_adversary("uniform").attack(m)


@pytest.mark.parametrize("attacked", [False, True])
def test_sampled_learner_expectations_converge_to_the_exact_ones(attacked):
    """The sampled mu and mu~ of the soft policy (fed shown states under the kernel) against
    feature_expectations: unbiased, the error shrinking like 1 / sqrt(episodes) (the
    truncation at 100 steps costs at most 0.9^100 / 0.1 = 3e-4 per feature)."""
    from neural_samm.irl.maxent import MCELearner

    m, phi, w, nu = _paper_grid_case()
    kernel = nu if attacked else None
    policy = soft_value_iteration(m, phi @ w, kernel, value_under_attack=False).policy
    exact = feature_expectations(m, policy, phi, kernel)
    rms = {}
    for n in (64, 4096):
        errors = []
        for seed in range(4):
            step = MCELearner(m, phi, kernel, expectations="sampled", episodes=n,
                              max_steps=100, seed=seed)(w)
            assert torch.allclose(step.soft.policy, policy, atol=1e-9, rtol=0)
            errors += [step.believed_mu - exact.believed, step.actual_mu - exact.actual]
            if not attacked:
                assert torch.equal(step.believed_mu, step.actual_mu)
        errors = torch.stack(errors)
        rms[n] = float(errors.pow(2).mean().sqrt())
        if n == 4096:
            assert float(errors.abs().max()) < 0.08, errors
    assert rms[4096] < 0.03 and rms[4096] < rms[64] / 4, rms


def test_sampled_runs_are_seeded_and_a_generator_is_a_seed():
    m, phi, w, nu = _paper_grid_case()
    mu = feature_expectations(m, soft_value_iteration(m, phi @ w, nu).policy, phi,
                              nu).believed
    kw = dict(expectations="sampled", episodes=40, max_steps=30, iterations=4)
    for fn, args in ((mce_irl, ()), (sa_mce_irl, (nu,))):
        a = fn(m, phi, mu, *args, seed=3, **kw)
        b = fn(m, phi, mu, *args, seed=3, **kw)
        g = fn(m, phi, mu, *args, generator=torch.Generator().manual_seed(3), seed=99, **kw)
        c = fn(m, phi, mu, *args, seed=4, **kw)
        assert a.expectations == "sampled" and a.evaluations == 5  # the start, 4 steps
        for other in (b, g):
            assert torch.equal(a.ws, other.ws) and torch.equal(a.mus, other.mus)
            assert a.gaps == other.gaps
        assert not torch.equal(a.ws, c.ws)
        # one generator chains runs: the second run continues its stream
        gen = torch.Generator().manual_seed(3)
        first = fn(m, phi, mu, *args, generator=gen, **kw)
        second = fn(m, phi, mu, *args, generator=gen, **kw)
        assert torch.equal(first.ws, a.ws) and not torch.equal(second.ws, a.ws)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_mce_with_sampled_expectations_recovers_the_exact_runs_reward(seed):
    """The paper grid's clean soft expert: 40 Adam steps on sampled expectations (300
    trajectories of 60 steps per gradient) against the exact run (L-BFGS to the optimum)."""
    from neural_samm.eval import reward_correlation

    m, phi, w, _ = _paper_grid_case()
    mu = feature_expectations(m, soft_value_iteration(m, phi @ w).policy, phi).actual
    exact = mce_irl(m, phi, mu)
    assert exact.converged
    sampled = mce_irl(m, phi, mu, expectations="sampled", episodes=300, max_steps=60,
                      iterations=40, lr=0.2, seed=seed)
    assert not sampled.converged  # the sampling noise keeps the gap above tol
    assert reward_correlation(phi @ exact.w, phi @ sampled.w).scc > 0.95


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_sa_mce_with_sampled_expectations_recovers_the_exact_runs_reward(seed):
    from neural_samm.eval import reward_correlation

    m, phi, w, nu = _paper_grid_case()
    mu = feature_expectations(m, soft_value_iteration(m, phi @ w, nu).policy, phi,
                              nu).believed
    exact = sa_mce_irl(m, phi, mu, nu)
    sampled = sa_mce_irl(m, phi, mu, nu, expectations="sampled", episodes=2000,
                         max_steps=80, iterations=100, lr=0.2, seed=seed)
    assert reward_correlation(phi @ exact.w, phi @ sampled.w).scc > 0.9


def test_bad_sampling_settings_are_refused_in_one_line():
    model, _, phi, _ = _problem(0)
    mu = torch.zeros(K, dtype=torch.float64)
    cases = [(dict(expectations="monte_carlo"), "expectations must be one of exact, sampled"),
             (dict(expectations="sampled", optimizer="lbfgs"), "optimizer='lbfgs' needs exact"),
             (dict(expectations="sampled", episodes=0), "episodes must be an int >= 1"),
             (dict(expectations="sampled", max_steps=2.5), "max_steps must be an int >= 1"),
             (dict(expectations="sampled", seed=-1), "seed must be an int >= 0")]
    for kwargs, message in cases:
        for fn in (mce_irl, sa_mce_irl):
            with pytest.raises(ValueError, match=message) as err:
                fn(model, phi, mu, **kwargs)
            assert "\n" not in str(err.value)
    with pytest.raises(TypeError, match=r"generator must be a torch\.Generator"):
        mce_irl(model, phi, mu, expectations="sampled", generator=0)


def test_mce_on_a_sparse_grid_does_not_depend_on_the_thread_count():
    """Above 400 states the solvers run on the caller's threads: a run at one and at two
    threads agrees to 1e-12 (the occupancy refined from the Newton factorisation)."""
    m, _ = _grid_problem(22)
    phi = torch.as_tensor(np.random.default_rng(0).random((m.num_states, 3)))
    r = phi @ torch.tensor([1.0, -0.5, 0.2], dtype=torch.float64)
    mu = feature_expectations(m, soft_value_iteration(m, r).policy, phi).actual
    before = torch.get_num_threads()
    runs = []
    try:
        for threads in (1, 2):
            torch.set_num_threads(threads)
            runs.append(mce_irl(m, phi, mu, iterations=8))
    finally:
        torch.set_num_threads(before)
    assert torch.allclose(runs[0].ws, runs[1].ws, atol=1e-12, rtol=0)
    assert torch.allclose(runs[0].mus, runs[1].mus, atol=1e-12, rtol=0)


@pytest.mark.parametrize("method,optimizer", [("mce", "adam"), ("mce", "lbfgs"),
                                              ("sa_mce", "adam"), ("sa_mce", "lbfgs")])
def test_history_holds_the_iterate_after_each_step(method, optimizer):
    """``ws[i]`` is the w after i steps (the final w of a run of i iterations), ``mus[i]``
    and ``gaps[i - 1]`` that w's own expectations and gap, solved again here. Adam and L-BFGS
    without a line search (sa_mce) call their closure at the point they step from, which
    the history used to record one step late (ws[1] was w = 0 again)."""
    m, phi, w_true, nu = _paper_grid_case()
    kernel = nu if method == "sa_mce" else None
    run = sa_mce_irl if method == "sa_mce" else mce_irl
    args = (nu,) if method == "sa_mce" else ()
    mu_E = feature_expectations(m, soft_value_iteration(m, phi @ w_true, kernel).policy, phi,
                                kernel)
    mu_E = mu_E.believed if method == "sa_mce" else mu_E.actual
    full = run(m, phi, mu_E, *args, optimizer=optimizer, iterations=4, tol=1e-12)
    assert full.ws.shape[0] == 5 and len(full.gaps) == 4
    assert torch.equal(full.ws[0], torch.zeros(phi.shape[1], dtype=torch.float64))
    assert not torch.equal(full.ws[1], full.ws[0])
    for i in range(1, 5):
        short = run(m, phi, mu_E, *args, optimizer=optimizer, iterations=i, tol=1e-12)
        assert torch.equal(full.ws[i], short.w), i
        policy = soft_value_iteration(m, phi @ full.ws[i], kernel).policy
        fe = feature_expectations(m, policy, phi, kernel)
        mu = fe.believed if method == "sa_mce" else fe.actual
        assert torch.allclose(full.mus[i], mu, atol=1e-9, rtol=0), i
        assert full.gaps[i - 1] == pytest.approx(float((mu_E - mu).norm()), abs=1e-9)
