"""The outer loop's repeated-iterate stop (irl/loop.py) and the inner solver's warm-start
schedule above 400 states (irl/solvers.py), each against an independent computation."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from neural_samm.adversaries import make_adversary
from neural_samm.irl import Iterate, max_margin_loop, max_margin_step
from neural_samm.irl import solvers as S
from neural_samm.irl.loop import REPEAT_TOL
from neural_samm.rl import PolicyResult, best_response
from neural_samm.samdp import GridWorld
from neural_samm.samdp.operators import DENSE_MAX_STATES


def _finite_class(seed: int, n: int = 7, k: int = 3):
    """A finite policy class (policy j = one-hot row j) with random feature expectations,
    the expert's mu~ outside their hull (a positive margin for ever), and the exact inner
    step of Abbeel & Ng: the policy of the class maximising w . mu, ties (within 1e-9,
    as the QP's active points are at its optimum) to the lowest index."""
    rng = np.random.default_rng(seed)
    mus = torch.from_numpy(rng.uniform(0.0, 5.0, size=(n, k)))
    mu_E = mus.max(0).values + torch.from_numpy(rng.uniform(0.5, 1.5, size=k))
    eye = torch.eye(n, dtype=torch.float64)

    def evaluate(w, history):
        score = mus @ w
        j = int((score >= score.max() - 1e-9).nonzero()[0, 0])
        return Iterate(eye[j], mus[j].clone(), value=float(mus[j] @ w))

    return mus, mu_E, Iterate(eye[0], mus[0].clone()), evaluate


@pytest.mark.parametrize("seed", range(4))
def test_loop_stops_at_a_repeated_iterate_with_the_qp_optimum_over_the_class(seed):
    """With an exact inner step over a finite class the max-margin loop reaches an iterate
    that repeats; it stops there with the w of the full run to the iteration cap (whose
    later iterates are all copies) and that w is the max-margin QP's optimum over the
    *whole* class (cvxpy, every member at once)."""
    mus, mu_E, initial, evaluate = _finite_class(100 + seed)
    kw = dict(initial=initial, weight_step="max_margin", iterations=40, eps=None,
              select="last")
    short = max_margin_loop(mu_E, evaluate, **kw)
    full = max_margin_loop(mu_E, evaluate, stop_on_repeat=False, **kw)
    assert short.stop_reason == "iterate repeated" and not short.converged
    assert full.stop_reason == "iterations" and full.iterations == 40
    n = short.iterations
    assert n < 40
    last = short.history[-1]
    for it in full.history[n:]:  # the full run only repeats the stopped one's last iterate
        assert float((it.w - last.w).abs().max()) <= 1e-9
        assert torch.equal(it.policy, last.policy)
    for select in ("last", "closest"):
        assert torch.allclose(short.weights(select), full.weights(select), atol=1e-9)
    reference = max_margin_step(mu_E, mus, solver="clarabel")
    assert float((last.w - reference.w).abs().max()) < 1e-5
    assert last.margin == pytest.approx(reference.margin, rel=1e-5)


def test_loop_does_not_stop_when_the_iterates_only_look_alike():
    """An inner step whose mu~ differs by more than the tolerance each time (as sampled
    expectations do) never counts as a repeat; a custom weight-step object turns the rule
    off; so does ``measure``."""
    _, mu_E, initial, evaluate = _finite_class(7)
    calls = [0]

    def noisy(w, history):
        calls[0] += 1
        it = evaluate(w, history)
        return Iterate(it.policy, it.believed_mu + 1e3 * REPEAT_TOL * calls[0])

    res = max_margin_loop(mu_E, noisy, initial=initial, weight_step="max_margin",
                          iterations=25, eps=None)
    assert res.stop_reason == "iterations" and res.iterations == 25
    from neural_samm.irl import MaxMarginWeights

    res = max_margin_loop(mu_E, evaluate, initial=initial, weight_step=MaxMarginWeights(),
                          iterations=25, eps=None)
    assert res.stop_reason == "iterations" and res.iterations == 25
    res = max_margin_loop(mu_E, evaluate, initial=initial, weight_step="max_margin",
                          iterations=25, eps=None,
                          measure=lambda h: (mu_E, torch.stack([i.believed_mu for i in h])))
    assert res.stop_reason == "iterations" and res.iterations == 25


# ------------------------------------------------------------ the warm-start schedule


def _fake_best_response(script):
    """A stand-in for best_response that records each call's (restarts, init given) and
    answers the J's of ``script``: (clean J, warm J) per call that runs both starts."""
    log, answers = [], iter(script)

    def fake(samdp, reward, kernel, *, restarts, init, **kw):
        log.append((restarts, init is not None))
        if restarts >= 2 and init is not None:
            Jc, Jw = next(answers)
            Js = (Jc, Jw)
        else:
            Js = (1.0,)
        return PolicyResult(policy=torch.zeros(1, 1), value=max(Js), values=torch.zeros(1),
                            method="fake", restarts=Js)

    return fake, log


class _Big:
    """Just enough of a problem above DENSE_MAX_STATES states for make_inner_solver."""

    num_states = DENSE_MAX_STATES + 1


def test_warm_start_schedule_sits_out_after_misses_and_resets_on_a_win(monkeypatch):
    """The documented rule, written out by hand: after the m-th miss in a row the warm start
    sits out min(2^(m-1), WARM_START_SIT_OUT) calls; a win (by more than WARM_START_WIN of
    |J|) resets the count; the first call (no warm start yet) runs as before."""
    win = 1.0 + 2 * S.WARM_START_WIN
    tie = 1.0 + 0.5 * S.WARM_START_WIN  # better, but not by enough to count
    script = [(1.0, tie), (1.0, 0.5), (1.0, win), (1.0, 0.9)] + [(1.0, 0.0)] * 6
    fake, log = _fake_best_response(script)
    monkeypatch.setattr(S, "best_response", fake)
    solve = S.make_inner_solver(_Big(), "best_response")
    solve(torch.zeros(1), None, None)
    for _ in range(40):
        solve(torch.zeros(1), None, torch.zeros(1, 1))
    ran = [i for i, (r, warm) in enumerate(log[1:], start=1) if r == 2 and warm]
    # misses at calls 1, 2 (sit out 1, then 2), a win at 5, then misses: sit out 1, 2, 4, 8,
    # 8, 8 (the cap)
    expected, call, misses = [], 1, 0
    for Jc, Jw in script:
        expected.append(call)
        if Jw > Jc + S.WARM_START_WIN * abs(Jc):
            misses, call = 0, call + 1
        else:
            misses += 1
            call += 1 + min(2 ** (misses - 1), S.WARM_START_SIT_OUT)
    assert expected == [1, 3, 6, 7, 9, 12, 17, 26, 35, 44][:len(expected)]
    assert ran == [c for c in expected if c <= 40]
    assert log[0] == (2, False)  # the first IRL iteration: the cold starts
    assert all(entry == (1, False) for i, entry in enumerate(log) if i not in ran and i)
    log.clear()
    fake2, log2 = _fake_best_response([(1.0, 0.0)] * 10)
    monkeypatch.setattr(S, "best_response", fake2)
    always = S.make_inner_solver(_Big(), "best_response", warm_start="always")
    for _ in range(10):
        always(torch.zeros(1), None, torch.zeros(1, 1))
    assert log2 == [(2, True)] * 10
    with pytest.raises(ValueError, match="warm_start must be one of won_recently, always"):
        S.make_inner_solver(_Big(), "best_response", warm_start="never")


def test_warm_start_schedule_on_a_grid_gives_the_direct_best_responses():
    """On a 21 x 20 grid (Frank-Wolfe-sized) under the uniform adversary, with a warm start
    that cannot win (always the same poor policy), the solver's answers are exactly
    best_response's: both starts (restarts=2, init) on the calls that run the warm start,
    the clean greedy start alone (restarts=1, no init) on the others, in the 1, 2, 4 pattern
    of sit-outs; on a paper-sized grid (the softmax ascent) every call keeps both starts."""
    g = GridWorld(rows=21, cols=20, goal=(20, 19), danger=((3, 4), (10, 10), (15, 3)),
                  initial=((0, 0, 0.7), (20, 0, 0.3)), gamma=0.9)
    m = g.build()
    assert m.num_states > DENSE_MAX_STATES
    R = torch.full((m.num_states,), -0.05, dtype=torch.float64)
    R[g.goal_state] = 1.0
    kernel = m.as_kernel(make_adversary("uniform").attack(m))
    poor = torch.zeros(m.num_states, m.num_actions, dtype=torch.float64)
    poor[:, 0] = 1.0
    kw = dict(reward_on="believed", steps=30)
    both = best_response(m, R, kernel, restarts=2, init=poor, **kw)
    clean = best_response(m, R, kernel, restarts=1, **kw)
    assert both.restarts[1] <= both.restarts[0] + S.WARM_START_WIN * abs(both.restarts[0])
    solve = S.make_inner_solver(m, "best_response", steps=30)
    got = [solve(R, kernel, poor) for _ in range(7)]
    pattern = [both, clean, both, clean, clean, both, clean]
    for res, ref in zip(got, pattern, strict=True):
        assert torch.equal(res.policy, ref.policy) and res.value == ref.value
        assert res.restarts == ref.restarts
    g5 = GridWorld(rows=5, cols=5, goal=(4, 4), danger=((1, 1),), initial=((0, 0, 1.0),),
                   gamma=0.9)
    m5 = g5.build()
    R5 = torch.zeros(m5.num_states, dtype=torch.float64)
    R5[g5.goal_state] = 1.0
    k5 = m5.as_kernel(make_adversary("uniform").attack(m5))
    init5 = torch.full((m5.num_states, m5.num_actions), 1.0 / m5.num_actions,
                       dtype=torch.float64)
    small = S.make_inner_solver(m5, "best_response", steps=20)
    ref5 = best_response(m5, R5, k5, reward_on="believed", restarts=2, steps=20, init=init5)
    for _ in range(3):
        res = small(R5, k5, init5)
        assert torch.equal(res.policy, ref5.policy) and len(res.restarts) == 2


@pytest.mark.slow
@pytest.mark.parametrize("seed", [101, 102])
def test_the_repeat_stop_on_a_32x32_grid_changes_nothing_but_the_iterations(seed, monkeypatch):
    """On a tune layout where the critic run reaches a fixed point (32 x 32, the stop at
    iteration 8 / 10), the whole pipeline with the stop and run on to 30 iterations without
    it select the same w and policy (a second, independent run of the loop's copies)."""
    import json

    from neural_samm.config import parse_config
    from neural_samm.irl import loop
    from neural_samm.jobs import pipeline
    from neural_samm.jobs.build import build_problem

    n = 32
    danger = [[2, 5], [n // 3, n // 2], [n - 5, n - 4]]
    initial = [[0, 1, 0.4], [1, n - 1, 0.2], [n - 1, 1, 0.2], [n // 2 - 1, 0, 0.2]]
    cfg = parse_config({}, ["adversary.kind=critic", f"seed={seed}", f"env.rows={n}",
                            f"env.cols={n}", f"env.goal=[{n - 1},{n - 1}]",
                            f"env.danger={json.dumps(danger)}",
                            f"env.initial={json.dumps(initial)}"],
                       default_name="paper_gridworld")
    runs = {}
    for stop in (True, False):
        monkeypatch.setitem(loop.max_margin_loop.__kwdefaults__, "stop_on_repeat", stop)
        problem = build_problem(cfg)
        runs[stop] = pipeline.run_experiment(problem, "critic", "samm", cfg.irl, cfg.demos,
                                             seed=seed).result
    short, full = runs[True], runs[False]
    assert short.stop_reason == "iterate repeated" and short.iterations < 30
    assert full.stop_reason == "iterations" and full.iterations == 30
    for select in ("last", "closest"):
        assert torch.allclose(short.weights(select), full.weights(select), atol=1e-9)
    assert torch.allclose(short.history[-1].policy, full.history[-1].policy, atol=1e-9)
