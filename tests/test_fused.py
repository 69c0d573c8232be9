"""Compiled sweeps of large tabular problems (neural_samm.samdp.fused; issue 15, item 4):
the same numbers as the eager sweeps, a clean fallback when compiling fails, and the switch.
Timings are in benchmarks/tabular_scaling.py."""

from __future__ import annotations

import pytest
import torch

from neural_samm.adversaries import solve_optimal_adversary
from neural_samm.samdp import fused, policy_evaluation, random_grid
from neural_samm.samdp.fused import FUSED_MIN_STATES, fused_enabled


@pytest.fixture
def fresh(monkeypatch):
    """The module's compiled functions and failure record, fresh for the test."""
    monkeypatch.setattr(fused, "_compiled", {})
    monkeypatch.setattr(fused, "_failed", [])


def _tables(S=300, K=5, J=4, seed=0):
    g = torch.Generator().manual_seed(seed)
    succ = torch.randint(0, S, (S, K), generator=g)
    W = torch.rand(S, J, K, generator=g, dtype=torch.float64)
    W /= W.sum(2, keepdim=True)
    r = torch.randn(S, J, generator=g, dtype=torch.float64)
    v = torch.randn(S, generator=g, dtype=torch.float64)
    return W, succ, r, v


def _eager(W, succ, r, v, gamma):  # by hand: a loop over k, no shared code with fused
    acc = torch.zeros_like(r)
    for k in range(succ.shape[1]):
        acc += W[:, :, k] * v[succ[:, k]].unsqueeze(1)
    return r + gamma * acc


def test_the_switch(monkeypatch):
    cpu = torch.device("cpu")
    monkeypatch.delenv("NEURAL_SAMM_FUSED", raising=False)
    assert fused_enabled(FUSED_MIN_STATES, cpu) and not fused_enabled(FUSED_MIN_STATES - 1, cpu)
    assert not fused_enabled(10**7, torch.device("meta"))
    monkeypatch.setenv("NEURAL_SAMM_FUSED", "0")
    assert not fused_enabled(10**7, cpu)
    monkeypatch.setenv("NEURAL_SAMM_FUSED", "1")
    assert fused_enabled(10, cpu)


def test_a_failed_compilation_warns_once_and_runs_eagerly(fresh, monkeypatch):
    def broken(fn, **kwargs):
        def call(*args):
            raise RuntimeError("no C++ compiler\nsecond line")
        return call

    monkeypatch.setattr(torch, "compile", broken)
    W, succ, r, v = _tables()
    with pytest.warns(RuntimeWarning, match=r"torch.compile failed \(RuntimeError: no C\+\+ "
                                            r"compiler\); the tabular sweeps run eagerly"):
        values, j = fused.min_backup(W, succ, v, r, 0.9)
    expected = _eager(W, succ, r, v, 0.9)
    torch.testing.assert_close(values, expected.min(1).values, rtol=0, atol=1e-13)
    assert torch.equal(j, expected.min(1).indices)
    monkeypatch.setenv("NEURAL_SAMM_FUSED", "1")
    assert not fused_enabled(10**7, torch.device("cpu"))  # no second try in this process
    back = fused.backup(W[:, 0], succ, v, r[:, 0], 0.9)  # eager, and no second warning
    torch.testing.assert_close(back, expected[:, 0], rtol=0, atol=1e-13)


@pytest.mark.slow
def test_compiled_sweeps_match_eager_ones(fresh):
    W, succ, r, v = _tables(S=3000, seed=1)
    expected = _eager(W, succ, r, v, 0.95)
    values, j = fused.min_backup(W, succ, v, r, 0.95)
    torch.testing.assert_close(values, expected.min(1).values, rtol=0, atol=1e-13)
    assert torch.equal(j, expected.min(1).indices)
    back = fused.backup(W[:, 1], succ, v, r[:, 1], 0.95)
    torch.testing.assert_close(back, expected[:, 1], rtol=0, atol=1e-13)
    assert not fused._failed


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_solvers_give_the_same_answers_with_compiled_sweeps(fresh, monkeypatch, seed):
    m = random_grid(40, 40, 5, seed=seed, slip=0.1).build()  # 1600 states: sweeps, not PI
    g = torch.Generator().manual_seed(seed)
    pi = torch.softmax(torch.randn(m.num_states, 4, generator=g, dtype=torch.float64), 1)
    reward = torch.randn(m.num_states, generator=g, dtype=torch.float64)
    out = {}
    for mode in ("0", "1"):
        monkeypatch.setenv("NEURAL_SAMM_FUSED", mode)
        out[mode] = (solve_optimal_adversary(m, pi, reward, solver="value_iteration"),
                     policy_evaluation(m, pi, reward))
    (adv0, pe0), (adv1, pe1) = out["0"], out["1"]
    assert not fused._failed
    torch.testing.assert_close(adv1.values, adv0.values, rtol=0, atol=1e-11)
    assert torch.equal(adv1.shown, adv0.shown)
    torch.testing.assert_close(pe1.v, pe0.v, rtol=0, atol=1e-11)
