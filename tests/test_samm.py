"""SAMM-IRL / Max-Margin IRL loop: numbers against independent computations."""

import pytest
import torch

from neural_samm.adversaries import RandomAdversary
from neural_samm.features import PaperGridFeatures, feature_table
from neural_samm.irl import make_inner_solver, max_margin_irl, max_margin_step, samm_irl
from neural_samm.rl import best_response, evaluate, value_iteration
from neural_samm.samdp import feature_expectations, paper_grid

W_TRUE = torch.tensor([0.68, 0.34, 0.34, -0.51, -0.17], dtype=torch.float64)


@pytest.fixture(scope="module")
def world():
    grid = paper_grid()
    samdp = grid.build()
    phi = feature_table(PaperGridFeatures(grid), grid)
    return grid, samdp, phi


def test_clean_irl_matches_expert_features_and_value(world):
    """Without an adversary, the learner's mu matches the expert's and its true value is
    within 1% of the expert's (Abbeel & Ng's guarantee)."""
    _, samdp, phi = world
    reward = phi @ W_TRUE
    expert = value_iteration(samdp, reward)
    mu_E = feature_expectations(samdp, expert.policy, phi).actual
    result = max_margin_irl(samdp, phi, mu_E, iterations=40, seed=0)
    best = result.closest
    assert best.distance < 1e-3
    # independent check of the reported distance and of the value
    mu_pi = feature_expectations(samdp, best.policy, phi, dense=True).actual
    assert float((mu_E - mu_pi).norm()) == pytest.approx(best.distance, abs=1e-8)
    v_learner = evaluate(samdp, best.policy, reward).value
    assert abs(v_learner - expert.value) <= 0.01 * abs(expert.value)
    # w . mu identity (Eq. 3): the value is linear in mu
    assert v_learner == pytest.approx(float(W_TRUE @ mu_pi), rel=1e-9)


def test_first_step_is_the_closed_form(world):
    """Iteration 1 of the QP: w = d / ||d||, t = ||d||, d = mu~_E - mu~^(0)."""
    _, samdp, phi = world
    kernel = RandomAdversary().attack(samdp)
    expert = best_response(samdp, phi @ W_TRUE, kernel, reward_on="believed")
    mu_E = feature_expectations(samdp, expert.policy, phi, kernel).believed
    result = samm_irl(samdp, phi, mu_E, adversary_kernel=kernel, qp="max_margin",
                      iterations=1, initial="uniform")
    uniform = torch.full((samdp.num_states, 4), 0.25, dtype=torch.float64)
    mu0 = feature_expectations(samdp, uniform, phi, kernel, dense=True).believed
    d = mu_E - mu0
    it = result.history[1]
    assert torch.allclose(it.w, d / d.norm(), atol=1e-10)
    assert it.margin == pytest.approx(float(d.norm()), rel=1e-10)
    # every later QP margin is the distance from mu~_E to the hull of the history
    result = samm_irl(samdp, phi, mu_E, adversary_kernel=kernel, qp="max_margin",
                      iterations=4, initial="uniform")
    for i in range(2, len(result.history)):
        mus = torch.stack([h.believed_mu for h in result.history[:i]])
        ref = max_margin_step(mu_E, mus, solver="clarabel")
        assert result.history[i].margin == pytest.approx(ref.margin, rel=1e-5)


def test_samm_beats_max_margin_under_uniform_attack(world):
    """Under a uniform adversary, SAMM-IRL's recovered reward correlates with the true one
    better than Max-Margin IRL's, and its observer matches the expert's believed mu~."""
    from scipy.stats import spearmanr

    _, samdp, phi = world
    kernel = RandomAdversary().attack(samdp)
    reward = phi @ W_TRUE
    expert = best_response(samdp, reward, kernel, reward_on="believed")
    mu_E = feature_expectations(samdp, expert.policy, phi, kernel).believed
    samm = samm_irl(samdp, phi, mu_E, adversary_kernel=kernel, iterations=20, seed=0)
    base = max_margin_irl(samdp, phi, mu_E, iterations=20, seed=0)
    scc_samm = spearmanr(reward.numpy(), (phi @ samm.w).numpy())[0]
    scc_base = spearmanr(reward.numpy(), (phi @ base.w).numpy())[0]
    assert scc_samm > 0.85
    assert scc_samm > scc_base + 0.1
    assert samm.final_distance < 0.05 < base.final_distance


def test_selection_rules(world):
    _, samdp, phi = world
    kernel = RandomAdversary().attack(samdp)
    expert = best_response(samdp, phi @ W_TRUE, kernel, reward_on="believed")
    mu_E = feature_expectations(samdp, expert.policy, phi, kernel).believed
    r = samm_irl(samdp, phi, mu_E, adversary_kernel=kernel, iterations=6, qp="max_margin")
    dists = [h.distance for h in r.history[1:]]
    assert r.closest.distance == min(dists)
    assert torch.equal(r.weights("last"), r.history[-1].w)
    assert torch.equal(r.weights("closest"), r.closest.w)
    lam = r.mixture
    assert float(lam.sum()) == pytest.approx(1.0) and bool((lam >= -1e-12).all())
    mixed_mu = lam @ torch.stack([h.believed_mu for h in r.history])
    # the mixture's mu~ is at least as close as any single iterate's (it is the hull point)
    assert float((mu_E - mixed_mu).norm()) <= min(h.distance for h in r.history) + 1e-9
    with pytest.raises(ValueError, match="select must be one of"):
        r.weights("best")


def test_sampled_expectations_close_to_exact(world):
    _, samdp, phi = world
    kernel = RandomAdversary().attack(samdp)
    expert = best_response(samdp, phi @ W_TRUE, kernel, reward_on="believed")
    mu_E = feature_expectations(samdp, expert.policy, phi, kernel).believed
    r = samm_irl(samdp, phi, mu_E, adversary_kernel=kernel, iterations=3, qp="max_margin",
                 expectations="sampled", episodes=2000, max_steps=150, seed=1)
    for h in r.history:
        exact = feature_expectations(samdp, h.policy, phi, kernel).believed
        assert float((exact - h.believed_mu).abs().max()) < 0.35  # ~4 SE at 2000 episodes


def test_bad_options_are_refused(world):
    _, samdp, phi = world
    mu = torch.zeros(5, dtype=torch.float64)
    for kwargs, match in [({"inner": "greedy"}, "inner must be one of"),
                          ({"qp": "lp"}, "qp must be one of"),
                          ({"expectations": "mc"}, "expectations must be one of"),
                          ({"adversary_mode": "adaptive"}, "needs the adversary"),
                          ({"iterations": 0}, "iterations must be >= 1")]:
        with pytest.raises(ValueError, match=match):
            samm_irl(samdp, phi, mu, **kwargs)
    with pytest.raises(ValueError, match="features must be"):
        samm_irl(samdp, phi[:, :3], mu)
    with pytest.raises(ValueError, match="needs solver='exact'"):
        make_inner_solver(samdp, "robust", solver="sarsa")
