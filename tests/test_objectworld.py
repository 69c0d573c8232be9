"""Object worlds: reward rule, distance features, span, observations, seeding, validation."""

import dataclasses
import doctest
import math

import pytest
import torch

import neural_samm.samdp.objectworld as objectworld_module
from neural_samm.features import PaperGridFeatures, feature_table
from neural_samm.samdp.grid import GridWorld
from neural_samm.samdp.objectworld import ObjectWorld, random_objectworld


def _hand_world(**overrides) -> ObjectWorld:
    spec = dict(rows=5, cols=5, goal=(4, 0), initial=((0, 2, 0.5), (2, 0, 0.5)),
                objects=((0, 0, 0), (4, 4, 1)))
    spec.update(overrides)
    return ObjectWorld(**spec)


def _lstsq_residual(A: torch.Tensor, b: torch.Tensor) -> float:
    """Relative residual ||A x* - b|| / ||b|| of the least-squares fit (rank-safe driver)."""
    x = torch.linalg.lstsq(A, b.unsqueeze(1), driver="gelsd").solution
    return float(((A @ x).squeeze(1) - b).norm() / b.norm())


# ---------------------------------------------------------------- reward rule
def test_hand_worked_true_reward_5x5():
    # colour 0 at (0, 0): [d_0 <= 3] is 1 unless row 4 or col 4 (Chebyshev).
    # colour 1 at (4, 4): [d_1 <= 2] is 1 iff row >= 2 and col >= 2.
    # R = -[d_0 <= 3] + 2 [d_1 <= 2] + 1 [goal (4, 0)]
    expected = torch.tensor([
        [-1, -1, -1, -1, 0],
        [-1, -1, -1, -1, 0],
        [-1, -1, 1, 1, 2],
        [-1, -1, 1, 1, 2],
        [1, 0, 2, 2, 2],
    ], dtype=torch.float64)
    R = _hand_world().true_reward()
    assert R.dtype == torch.float64 and R.shape == (25,)
    assert torch.equal(R.view(5, 5), expected)
    # goal bonus is a field; the object terms still apply on the goal cell
    R0 = _hand_world(goal_reward=0.0, goal=(2, 2)).true_reward().view(5, 5)
    assert R0[2, 2] == 1.0 and R0[4, 0] == 0.0


def test_levine_agreement_except_colour1_only_cells():
    # the linear rule equals Levine's product rule except on cells near colour 1 only (+2 vs 0)
    for seed in range(5):
        w = random_objectworld(9, 9, 6, seed=seed, goal_reward=0.0)
        d = w.nearest_distance()
        near0, near1 = d[:, 0] <= 3, d[:, 1] <= 2
        levine = torch.where(near0 & near1, 1.0, torch.where(near0, -1.0, 0.0)).double()
        R = w.true_reward()
        same = ~(near1 & ~near0)
        assert torch.equal(R[same], levine[same])
        assert torch.all(R[~same] == 2.0)


# ---------------------------------------------------------------- distance features
def _brute_distance_features(w: ObjectWorld) -> list[list[float]]:
    rows = []
    for r in range(w.rows):
        for c in range(w.cols):
            row = []
            for colour in range(w.n_colours):
                ds = [max(abs(r - orow), abs(c - ocol)) for orow, ocol, oc in w.objects
                      if oc == colour]
                dmin = min(ds) if ds else math.inf
                for k in range(1, w.max_dist + 1):
                    row.append(1.0 if dmin <= k else 0.0)
            rows.append(row)
    return rows


@pytest.mark.parametrize("seed,n_colours,max_dist", [(0, 2, 3), (1, 3, 5), (2, 4, 4)])
def test_distance_features_brute_force(seed, n_colours, max_dist):
    w = random_objectworld(7, 9, 5, n_colours, seed=seed, n_danger=2, max_dist=max_dist)
    F = w.distance_features()
    assert F.dtype == torch.float64 and F.shape == (63, n_colours * max_dist)
    assert F.tolist() == _brute_distance_features(w)
    assert len(w.distance_feature_names()) == F.shape[1]
    assert w.distance_feature_names()[max_dist] == "colour1_within_1"


def test_distance_features_missing_colour_is_all_zero():
    w = _hand_world(objects=((2, 2, 0),), n_colours=3)
    F = w.distance_features().view(25, 3, 3)
    assert F[:, 1:].sum() == 0
    assert F.tolist() == torch.tensor(_brute_distance_features(w)).view(25, 3, 3).tolist()
    assert torch.isinf(w.nearest_distance()[:, 1:]).all()


# ---------------------------------------------------------------- linear span
@pytest.mark.parametrize("seed", range(5))
def test_true_reward_exactly_linear_in_ideal_features(seed):
    w = random_objectworld(10, 10, 6, 3, seed=seed, n_danger=2, goal_reward=1.5)
    R, X = w.true_reward(), w.ideal_features()
    assert X.shape == (100, 3 * w.max_dist + 1)
    assert torch.equal(X[:, :-1], w.distance_features()) and X[:, -1].sum() == 1
    assert _lstsq_residual(X, R) < 1e-9
    assert torch.allclose(X @ w.true_reward_weights(), R, atol=0, rtol=0)


def test_paper_features_cannot_express_true_reward():
    residuals, with_bias = [], []
    for seed in range(10):
        w = random_objectworld(10, 10, 6, seed=seed, n_danger=2)
        phi = feature_table(PaperGridFeatures(w.grid()), w.grid())
        assert phi.shape == (100, 5)
        # ObjectWorld's coords observations are the grid's, so the table is the same
        assert torch.equal(phi, feature_table(PaperGridFeatures(w), w))
        R = w.true_reward()
        residuals.append(_lstsq_residual(phi, R))
        ones = torch.ones(100, 1, dtype=torch.float64)
        with_bias.append(_lstsq_residual(torch.cat([phi, ones], 1), R))
    # measured (seeds 0-9): mean 0.81 (min 0.63); with a bias column mean 0.76 (min 0.63)
    assert sum(residuals) / len(residuals) > 0.3
    assert sum(with_bias) / len(with_bias) > 0.3
    assert min(residuals) > 0.1


# ---------------------------------------------------------------- observations
def test_image_observation_channels():
    w = _hand_world(danger=((1, 3),), objects=((0, 0, 0), (4, 4, 1), (2, 3, 2)), n_colours=3)
    assert w.image_channels == 6
    states = torch.tensor([[0, 7, 24], [12, 3, 3]])
    img = w.observe(states, "image")
    assert img.shape == (2, 3, 6, 5, 5) and img.dtype == torch.float32
    base = w.grid().observe(states, "image")
    assert torch.equal(img[..., :3, :, :], base)
    for i in range(2):
        for j in range(3):
            s = int(states[i, j])
            assert img[i, j, 0, s // 5, s % 5] == 1 and img[i, j, 0].sum() == 1
            assert img[i, j, 1, 4, 0] == 1 and img[i, j, 1].sum() == 1
            assert img[i, j, 2, 1, 3] == 1 and img[i, j, 2].sum() == 1
            for r, c, colour in w.objects:
                assert img[i, j, 3 + colour, r, c] == 1
            assert img[i, j, 3:].sum() == len(w.objects)


@pytest.mark.parametrize("mode", ["index", "coords", "one_hot"])
def test_other_observation_modes_match_grid(mode):
    w = random_objectworld(6, 7, 4, seed=3)
    s = torch.arange(w.num_states).view(6, 7)
    assert torch.equal(w.observe(s, mode), w.grid().observe(s, mode))
    with pytest.raises(ValueError, match="observation mode"):
        w.observe(s, "pixels")


# ---------------------------------------------------------------- build / grid
@pytest.mark.parametrize("overrides", [{}, dict(slip=0.2, perturb_radius=2, perturb_goal=False),
                                       dict(terminal_goal=True, gamma=0.95)])
def test_build_equals_grid_build(overrides):
    w = random_objectworld(6, 8, 5, seed=4, n_danger=3, **overrides)
    g = w.grid()
    assert type(g) is GridWorld and isinstance(w, GridWorld)
    for f in dataclasses.fields(GridWorld):
        assert getattr(g, f.name) == getattr(w, f.name)
    a, b = w.build(), g.build()
    assert torch.equal(a.dense_transitions(), b.dense_transitions())
    assert torch.equal(a.initial, b.initial) and a.gamma == b.gamma
    assert a.perturbation_sets() == b.perturbation_sets()
    assert torch.equal(a.terminal, b.terminal)


# ---------------------------------------------------------------- random_objectworld
def test_random_objectworld_seeded_and_placement():
    a = random_objectworld(8, 8, 7, 3, seed=11, n_danger=3)
    b = random_objectworld(8, 8, 7, 3, seed=11, n_danger=3)
    c = random_objectworld(8, 8, 7, 3, seed=12, n_danger=3)
    assert a == b and hash(a) == hash(b)
    assert torch.equal(a.true_reward(), b.true_reward())
    assert a != c
    for w in (a, c):
        cells = [(r, col) for r, col, _ in w.objects]
        assert len(set(cells)) == 7 and w.goal not in cells
        assert not set(cells) & set(w.danger)
        assert not set(cells) & {(r, col) for r, col, _ in w.initial}
        assert {k for _, _, k in w.objects} == {0, 1, 2}
        assert len(w.initial) == 4 and abs(sum(p for *_, p in w.initial) - 1) < 1e-12
        assert len(w.danger) == 3 and w.goal not in w.danger
    d = random_objectworld(8, 8, 2, seed=0, gamma=0.5, goal_reward=0.0)
    assert d.gamma == 0.5 and d.goal_reward == 0.0 and d.n_colours == 2


def test_random_objectworld_rejects_impossible():
    with pytest.raises(ValueError, match="cannot place"):
        random_objectworld(5, 5, 30, seed=0)
    with pytest.raises(ValueError, match="rows and cols"):
        random_objectworld(4, 6, 2, seed=0)
    with pytest.raises(ValueError, match="n_colours"):
        random_objectworld(6, 6, 2, 1, seed=0)


# ---------------------------------------------------------------- validation
@pytest.mark.parametrize("overrides,field", [
    (dict(rows=4), "ObjectWorld.rows"),
    (dict(cols=3), "ObjectWorld.cols"),
    (dict(objects=((5, 0, 0),)), "ObjectWorld.objects"),
    (dict(objects=((0, -1, 0),)), "ObjectWorld.objects"),
    (dict(objects=((0, 0, 2),)), "ObjectWorld.objects"),
    (dict(objects=((0, 0, -1),)), "ObjectWorld.objects"),
    (dict(objects=((1, 1, 0), (1, 1, 1))), "ObjectWorld.objects"),
    (dict(objects=((1, 1),)), "ObjectWorld.objects"),
    (dict(objects=((1.5, 1, 0),)), "ObjectWorld.objects"),
    (dict(objects=5), "ObjectWorld.objects"),
    (dict(n_colours=1), "ObjectWorld.n_colours"),
    (dict(n_colours=True), "ObjectWorld.n_colours"),
    (dict(max_dist=2), "ObjectWorld.max_dist"),
    (dict(goal_reward=math.nan), "ObjectWorld.goal_reward"),
    (dict(goal_reward="big"), "ObjectWorld.goal_reward"),
    (dict(goal=(9, 9)), "goal"),
    (dict(slip=1.0), "slip"),
])
def test_validation_names_the_field(overrides, field):
    with pytest.raises(ValueError, match=field):
        _hand_world(**overrides)


def test_validation_messages_are_specific():
    with pytest.raises(ValueError, match=r"outside the 5x5 grid"):
        _hand_world(objects=((5, 0, 0),))
    with pytest.raises(ValueError, match=r"colour 2, outside \[0, 2\)"):
        _hand_world(objects=((0, 0, 2),))
    with pytest.raises(ValueError, match=r"more than one object on cell\(s\) \[\(1, 1\)\]"):
        _hand_world(objects=((1, 1, 0), (1, 1, 1)))


def test_frozen_and_normalised():
    w = _hand_world(objects=[[0, 0, 0], (4, 4, 1)], goal_reward=2)
    assert w.objects == ((0, 0, 0), (4, 4, 1)) and isinstance(w.goal_reward, float)
    with pytest.raises(dataclasses.FrozenInstanceError):
        w.objects = ()  # type: ignore[misc]
    assert ObjectWorld(rows=5, cols=5, goal=(0, 0), initial=((1, 1, 1.0),)).true_reward().sum() \
        == 1.0  # no objects: only the goal bonus


def test_module_doctests():
    assert doctest.testmod(objectworld_module).failed == 0
