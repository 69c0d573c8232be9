"""Pretraining objectives across layouts (``features/across.py``): the span residuals
against least squares solved independently (numpy), and the shared-readout objective."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from neural_samm.features import make_features
from neural_samm.features.across import (
    LayoutData,
    pretrain_across_layouts,
    shared_span_residual,
    span_residual,
)
from neural_samm.samdp.families import GridFamily


def _numpy_relative_residual(z: np.ndarray, r: np.ndarray) -> float:
    """The affine least-squares residual of r on [z, 1] (no ridge), relative to centred r."""
    design = np.column_stack([z, np.ones(len(z))])
    coef, *_ = np.linalg.lstsq(design, r, rcond=None)
    rc = r - r.mean()
    return float(((r - design @ coef) ** 2).sum() / (rc ** 2).sum())


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_span_residual_is_the_affine_least_squares_residual(seed):
    gen = np.random.default_rng(seed)
    z, r = gen.normal(size=(40, 3)), gen.normal(size=40)
    got = span_residual(torch.from_numpy(z), torch.from_numpy(r), ridge=0.0).item()
    assert got == pytest.approx(_numpy_relative_residual(z, r), rel=1e-10)
    exact = torch.from_numpy(z @ [0.5, -2.0, 1.0] + 3.0)
    assert span_residual(torch.from_numpy(z), exact, ridge=0.0).item() < 1e-20


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_shared_span_residual_against_weighted_stacked_least_squares(seed):
    """One coefficient vector for every layout, offsets per layout, each layout weighted by
    1 / ||r_i - mean||^2: the same as ordinary least squares on the stacked, centred and
    scaled rows of every layout."""
    gen = np.random.default_rng(seed)
    zs = [gen.normal(size=(n, 3)) for n in (20, 31, 27)]
    rs = [gen.normal(size=len(z)) for z in zs]
    rows, targets = [], []
    for z, r in zip(zs, rs, strict=True):
        zc, rc = z - z.mean(0), r - r.mean()
        scale = 1.0 / np.sqrt((rc ** 2).sum())
        rows.append(zc * scale)
        targets.append(rc * scale)
    coef, *_ = np.linalg.lstsq(np.vstack(rows), np.concatenate(targets), rcond=None)
    want = np.mean([((t - a @ coef) ** 2).sum() for a, t in zip(rows, targets, strict=True)])
    got = shared_span_residual([torch.from_numpy(z) for z in zs],
                               [torch.from_numpy(r) for r in rs], ridge=0.0).item()
    assert got == pytest.approx(want, rel=1e-10)


def test_shared_readout_sees_what_per_layout_readouts_hide():
    """Rewards that are each layout's own linear function of its features: every per-layout
    residual is 0, the shared one is not; with one rule plus offsets both are 0."""
    gen = np.random.default_rng(3)
    zs = [torch.from_numpy(gen.normal(size=(30, 3))) for _ in range(3)]
    own = [z @ torch.tensor(c, dtype=z.dtype) for z, c in
           zip(zs, ([1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0]), strict=True)]
    assert max(span_residual(z, r, ridge=0.0).item() for z, r in zip(zs, own, strict=True)) < 1e-20
    assert shared_span_residual(zs, own, ridge=0.0).item() > 0.3
    rule = torch.tensor([0.3, -1.0, 2.0], dtype=torch.float64)
    same = [z @ rule + offset for z, offset in zip(zs, (0.0, 5.0, -2.0), strict=True)]
    assert shared_span_residual(zs, same, ridge=0.0).item() < 1e-20


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_reward_rule_pretraining_lowers_the_shared_residual_on_layouts_it_never_saw(seed):
    """A coord encoder trained with ``reward_rule`` on four family layouts (a goal-minus-
    danger rule), 60 steps, three encoder seeds: the shared residual on two other layouts
    falls below what the untrained encoder leaves, and below what per-layout ``rewards``
    training leaves there."""
    family = GridFamily()

    def data(indices):
        out = []
        for i in indices:
            grid = family.layout(i)
            obs = grid.observe(torch.arange(grid.num_states), "image")
            reward = -grid.danger_mask().float()
            reward[grid.goal_state] = 1.0
            out.append(LayoutData(obs, reward))
        return out

    train, held = data(range(4)), data(range(100, 102))

    def shared(encoder):
        with torch.no_grad():
            return shared_span_residual([encoder(d.observations.float()) for d in held],
                                        [d.reward for d in held]).item()

    first = family.layout(0)
    results = {}
    for objective in ("none", "rewards", "reward_rule"):
        enc = make_features("learned", first, encoder="coord", obs="image", dim=3, seed=seed)
        if objective != "none":
            losses = pretrain_across_layouts(enc, train, objective, steps=60, seed=seed).losses
            assert losses[-1] < losses[0]
        results[objective] = shared(enc)
    assert results["reward_rule"] < results["none"]
    assert results["reward_rule"] < results["rewards"], results
