"""Feature maps: one contract every kind passes, plus RBF, subsets and learned encoders.

Lipschitz bounds are checked against independent computations: empirical ratios
||phi(x) - phi(y)|| / ||x - y|| over many pairs (cells, random continuous points, random and
Jacobian-guided perturbations) and, for the encoders, norms recomputed here with
``torch.linalg.svdvals`` from explicit matrices.
"""

import itertools
import math

import pytest
import torch
import torch.nn.functional as F
from torch.func import jacrev, vmap

from neural_samm.features import (
    FEATURE_KINDS,
    LEARNED_DEFAULT_DIM,
    PAPER_FEATURE_NAMES,
    CNNEncoder,
    FeatureMap,
    FeatureSpec,
    FeatureSubset,
    MLPEncoder,
    PaperGridFeatures,
    RBFFeatures,
    conv_operator_norm_bound,
    effective_weight,
    feature_table,
    make_features,
    parse_feature_spec,
    select_features,
)
from neural_samm.features import learned as learned_module
from neural_samm.samdp import paper_grid

GRID = paper_grid()
S = GRID.num_states

# kind -> (make_features arguments, pairs on which the bound holds: "cells" for maps defined
# on the grid's cells only, "continuous" for maps defined (and Lipschitz) on all inputs)
CASES = {
    "paper_grid": (("paper_grid",), {}, "cells"),
    "one_hot": (("one_hot",), {}, "cells"),
    "rbf": (("rbf",), {}, "continuous"),
    "subset_keep": (("paper_grid[goal_reached,danger_zone]",), {}, "cells"),
    "subset_drop": (("paper_grid[-danger]",), {}, "cells"),
    "subset_rbf": (("rbf[-rbf_2_2]",), {"per_axis": 3}, "continuous"),
    "mlp_coords": (("learned",), {"encoder": "mlp", "obs": "coords"}, "continuous"),
    "mlp_coords_sn": (("learned",), {"obs": "coords", "spectral_norm": True}, "continuous"),
    "mlp_one_hot": (("learned",), {"obs": "one_hot"}, "continuous"),
    "mlp_one_hot_sn": (("learned",), {"obs": "one_hot", "spectral_norm": True}, "continuous"),
    "cnn_image": (("learned",), {"encoder": "cnn", "dim": 6}, "continuous"),
    "cnn_image_sn": (("learned",), {"encoder": "cnn", "spectral_norm": True}, "continuous"),
    "subset_mlp": (("learned[z1,z4,z0]",), {"seed": 3}, "continuous"),
    "local_image": (("learned",), {"encoder": "local", "dim": 4}, "continuous"),
}


def build(case: str) -> FeatureMap:
    args, options, _ = CASES[case]
    return make_features(*args, GRID, **options)


def pair_ratio(fm: FeatureMap, x: torch.Tensor, y: torch.Tensor) -> float:
    """max ||phi(x) - phi(y)|| / ||x - y|| over the pairs (rows of x, y)."""
    with torch.no_grad():
        num = (fm(x) - fm(y)).double().flatten(1).norm(dim=1)
    den = (x - y).double().flatten(1).norm(dim=1)
    keep = den > 1e-9
    return float((num[keep] / den[keep]).max())


def cell_pairs(obs_mode: str) -> tuple[torch.Tensor, torch.Tensor]:
    i, j = torch.triu_indices(S, S, 1)
    obs = GRID.observe(torch.arange(S), obs_mode)
    return obs[i], obs[j]


def random_pairs(obs_mode: str, n: int, gen: torch.Generator):
    """Random continuous points near the grid, each with a partner at several scales."""
    if obs_mode == "coords":
        x = torch.rand(n, 2, generator=gen, dtype=torch.float64)
        x = x * torch.tensor([GRID.rows + 1.0, GRID.cols + 1.0], dtype=torch.float64) - 1
    else:
        x = GRID.observe(torch.randint(S, (n,), generator=gen), obs_mode).double()
        x = x + 0.2 * torch.randn(x.shape, generator=gen, dtype=torch.float64)
    scale = 10.0 ** (torch.rand(n, generator=gen, dtype=torch.float64) * 2.5 - 2)
    step = torch.randn(x.shape, generator=gen, dtype=torch.float64)
    y = x + step * scale.reshape(n, *[1] * (x.ndim - 1))
    return x, y


def jacobian_pairs(fm: FeatureMap, x: torch.Tensor, step: float = 1e-2):
    """Pairs (x, x + step v) with v the top right-singular vector of phi's Jacobian at x."""
    x = x.float()
    jac = vmap(jacrev(fm))(x).reshape(x.shape[0], fm.dim, -1).double()
    v = torch.linalg.svd(jac.detach()).Vh[:, 0].reshape(x.shape)
    return x, x + step * v.float()


def empirical_lipschitz(fm: FeatureMap, domain: str, seed: int = 0) -> float:
    """Largest ratio over cell pairs and, where phi is defined off the cells, random and
    Jacobian-guided pairs (learned maps read float32; the others get float64)."""
    gen = torch.Generator().manual_seed(seed)
    ratios = [pair_ratio(fm, *cell_pairs(fm.obs_mode))]
    if domain == "continuous":
        x, y = random_pairs(fm.obs_mode, 3000, gen)
        if list(fm.parameters()):
            x, y = x.float(), y.float()
        ratios.append(pair_ratio(fm, x, y))
        base = torch.cat([GRID.observe(torch.arange(S), fm.obs_mode), x[:100].float()])
        ratios.append(pair_ratio(fm, *jacobian_pairs(fm, base)))
    return max(ratios)


# ----------------------------------------------------------------------- the shared contract


@pytest.mark.parametrize("case", list(CASES))
def test_feature_map_contract(case):
    fm = build(case)
    assert isinstance(fm, FeatureMap)
    assert fm.obs_mode in ("index", "coords", "one_hot", "image")
    assert len(fm.names) == fm.dim == len(set(fm.names)) > 0
    gen = torch.Generator().manual_seed(1)
    for batch in [(), (7,), (2, 3)]:
        states = torch.randint(S, batch, generator=gen)
        obs = GRID.observe(states, fm.obs_mode)
        phi = fm(obs)
        assert phi.shape == (*batch, fm.dim)
        assert phi.dtype.is_floating_point
        assert torch.isfinite(phi).all() and (phi >= 0).all() and (phi <= 1).all()
        # each batch element is the map of its own observation
        flat = fm(obs.reshape(-1, *obs.shape[len(batch):]))
        torch.testing.assert_close(phi.reshape(-1, fm.dim), flat)
    table = feature_table(fm, GRID)
    assert table.shape == (S, fm.dim) and table.dtype == torch.float64
    torch.testing.assert_close(table.float(),
                               fm(GRID.observe(torch.arange(S), fm.obs_mode)).float())
    bound = fm.lipschitz_bound()
    if bound is not None:
        emp = empirical_lipschitz(fm, CASES[case][2])
        assert emp <= bound * (1 + 1e-5), (emp, bound)


def test_feature_kinds():
    assert FEATURE_KINDS == ("paper_grid", "one_hot", "rbf", "learned")


# ----------------------------------------------------------------------- RBF


def test_rbf_values_by_hand():
    rbf = RBFFeatures(GRID)  # 3 x 3 lattice at rows/cols 0, 2, 4; sigma = spacing = 2
    assert rbf.names == ("rbf_0_0", "rbf_0_2", "rbf_0_4", "rbf_2_0", "rbf_2_2", "rbf_2_4",
                         "rbf_4_0", "rbf_4_2", "rbf_4_4")
    assert rbf.bandwidth == 2.0
    phi = rbf(torch.tensor([1.0, 1.0], dtype=torch.float64))
    # squared distances from (1, 1): 2 to the four centres around it, 10 to (0,4) (4,0) (2,4)
    # (4,2): 1 + 9, 18 to (4, 4); phi = exp(-d2 / 8)
    d2 = torch.tensor([2, 2, 10, 2, 2, 10, 10, 10, 18], dtype=torch.float64)
    torch.testing.assert_close(phi, torch.exp(-d2 / 8))
    assert rbf(torch.tensor([4.0, 4.0]))[-1] == 1.0
    assert rbf.lipschitz_bound() == pytest.approx(3 * math.exp(-0.5) / 2)

    custom = RBFFeatures(GRID, centers=[[0.0, 0.0], [1.5, 2.0]], bandwidth=1.0)
    assert custom.names == ("rbf_0_0", "rbf_1.5_2")
    phi = custom(torch.tensor([[1.0, 0.0]], dtype=torch.float64))
    torch.testing.assert_close(phi, torch.tensor([[math.exp(-0.5), math.exp(-(0.25 + 4) / 2)]],
                                                 dtype=torch.float64))
    assert custom.lipschitz_bound() == pytest.approx(math.sqrt(2) * math.exp(-0.5))


def test_rbf_single_bump_bound_is_tight():
    # one bump: the bound exp(-1/2)/sigma is its gradient's norm at distance sigma
    sigma = 1.5
    rbf = RBFFeatures(GRID, centers=[[2.0, 2.0]], bandwidth=sigma)
    x = torch.tensor([[2.0 + sigma, 2.0]], dtype=torch.float64)
    y = x + torch.tensor([[1e-6, 0.0]], dtype=torch.float64)
    assert pair_ratio(rbf, x, y) == pytest.approx(rbf.lipschitz_bound(), rel=1e-5)


def test_rbf_errors():
    with pytest.raises(ValueError, match="bandwidth"):
        RBFFeatures(GRID, bandwidth=0.0)
    with pytest.raises(ValueError, match="bandwidth"):
        RBFFeatures(GRID, centers=[[0, 0]])
    with pytest.raises(ValueError, match="distinct"):
        RBFFeatures(GRID, centers=[[0, 0], [0, 0]], bandwidth=1.0)
    with pytest.raises(ValueError, match="coords"):
        RBFFeatures(GRID)(torch.zeros(3))
    assert RBFFeatures(paper_grid(), per_axis=1).names == ("rbf_2_2",)


# ----------------------------------------------------------------------- subsets


def test_parse_feature_spec():
    assert parse_feature_spec("paper_grid") == FeatureSpec("paper_grid", None, ())
    assert parse_feature_spec("paper_grid[-danger_zone]") == FeatureSpec(
        "paper_grid", None, ("danger_zone",))
    assert parse_feature_spec("paper_grid[goal_reached,danger_zone]") == FeatureSpec(
        "paper_grid", ("goal_reached", "danger_zone"), ())
    spec = parse_feature_spec(" paper_grid[ goal, horizontal ,vertical,danger,boundary] ")
    assert spec.keep == PAPER_FEATURE_NAMES and spec.is_subset
    assert parse_feature_spec("paper_grid[-goal,-boundary]").drop == ("goal_reached",
                                                                     "near_boundary")
    # other kinds are checked against the built map, not here
    assert parse_feature_spec("rbf[-rbf_0_0]") == FeatureSpec("rbf", None, ("rbf_0_0",))


@pytest.mark.parametrize("spec, match", [
    ("paper_grid[dangr]", "allowed: goal_reached, horizontal_direction, vertical_direction, "
                          "danger_zone, near_boundary"),
    ("paper_grid[-goal,-nope]", "unknown feature 'nope'"),
    ("paper_grid[]", "empty feature name"),
    ("paper_grid[goal,]", "empty feature name"),
    ("paper_grid[goal,-danger]", "not both"),
    ("paper_grid[goal,goal_reached]", "named twice"),
    ("paper_grid[-goal,-horizontal,-vertical,-danger,-boundary]", "drops every feature"),
    ("paper_grid[goal", "is not 'kind'"),
    ("", "is not 'kind'"),
])
def test_parse_feature_spec_errors(spec, match):
    with pytest.raises(ValueError, match=match):
        parse_feature_spec(spec)


def test_unknown_name_lists_aliases():
    with pytest.raises(ValueError, match="aliases: goal=goal_reached"):
        parse_feature_spec("paper_grid[gaol]")


def test_subset_values_and_bounds():
    full = feature_table(make_features("paper_grid", GRID), GRID)
    drop = make_features("paper_grid[-danger]", GRID)
    assert drop.names == ("goal_reached", "horizontal_direction", "vertical_direction",
                          "near_boundary")
    torch.testing.assert_close(feature_table(drop, GRID), full[:, [0, 1, 2, 4]])
    keep = make_features("paper_grid[danger,goal]", GRID)  # keeps the given order
    assert keep.names == ("danger_zone", "goal_reached") and keep.obs_mode == "coords"
    torch.testing.assert_close(feature_table(keep, GRID), full[:, [3, 0]])
    # per-feature bounds: indicators 1, directions 1/(C-1) = 1/4 and 1/(R-1) = 1/4
    assert keep.lipschitz_bound() == pytest.approx(math.sqrt(2))
    assert drop.lipschitz_bound() == pytest.approx(math.sqrt(2 + 2 / 16))
    assert make_features("paper_grid[horizontal]", GRID).lipschitz_bound() == pytest.approx(0.25)
    # one-hot: any two cells differ in two features, so sqrt(2) stays the bound
    cells = make_features("one_hot[cell_0_0,cell_1_0,cell_4_4]", GRID)
    assert cells.lipschitz_bound() == pytest.approx(math.sqrt(2))
    base = PaperGridFeatures(GRID)
    assert select_features(base) is base
    assert FeatureSubset(base, ["vertical"]).names == ("vertical_direction",)


def test_subset_errors():
    base = PaperGridFeatures(GRID)
    with pytest.raises(ValueError, match="unknown feature 'x'"):
        FeatureSubset(base, ["x"])
    with pytest.raises(ValueError, match="at least one"):
        FeatureSubset(base, [])
    with pytest.raises(ValueError, match="allowed: rbf_0_0"):
        make_features("rbf[rbf_9_9]", GRID)
    with pytest.raises(ValueError, match="leaves no feature"):
        make_features("learned[-z0,-z1]", GRID, dim=2)


def test_learned_subset_bound_is_certified_on_its_rows():
    enc = make_features("learned", GRID, seed=3)
    sub = make_features("learned[z1,z4,z0]", GRID, seed=3)
    assert sub.lipschitz_bound() == pytest.approx(enc.lipschitz_bound([1, 4, 0]))
    assert sub.lipschitz_bound() <= enc.lipschitz_bound()


# ----------------------------------------------------------------------- registry


def test_make_features_options_and_errors():
    assert make_features("learned", GRID).dim == LEARNED_DEFAULT_DIM
    enc = make_features("learned", GRID, encoder="mlp", obs="one_hot", dim=3, seed=2)
    assert not enc.training  # a fixed function until someone trains it
    assert isinstance(enc, MLPEncoder) and enc.obs_mode == "one_hot" and enc.names == (
        "z0", "z1", "z2")
    cnn = make_features("learned", GRID, encoder="cnn", dim=4)
    assert isinstance(cnn, CNNEncoder) and cnn.obs_mode == "image"
    assert make_features("rbf", GRID, per_axis=2).dim == 4
    with pytest.raises(ValueError, match="paper_grid, one_hot, rbf, learned"):
        make_features("paper_gird", GRID)
    with pytest.raises(ValueError, match="unknown option"):
        make_features("paper_grid", GRID, dim=3)
    with pytest.raises(ValueError, match="reads obs image"):
        make_features("learned", GRID, encoder="cnn", obs="coords")
    with pytest.raises(ValueError, match="mlp, cnn"):
        make_features("learned", GRID, encoder="rnn")


# ----------------------------------------------------------------------- learned encoders


def subset_sum_bound(block: list[torch.Tensor]) -> float:
    """The averaged-activation bound by brute force over the 2^(m-1) cuts of the chain.

    ``block`` holds explicit float64 matrices A_1..A_m; each ReLU between A_l and A_{l+1}
    is cut (a block boundary) or merged; the bound is the mean over cuts of the product of
    the blocks' exact norms.
    """
    m = len(block)
    total = 0.0
    for cuts in itertools.product([False, True], repeat=m - 1):
        norm, run = 1.0, block[0]
        for cut, a in zip(cuts, block[1:], strict=True):
            if cut:
                norm *= float(torch.linalg.svdvals(run)[0])
                run = a
            else:
                run = a @ run
        total += norm * float(torch.linalg.svdvals(run)[0])
    return total / 2 ** (m - 1)


def mlp_matrices(enc: MLPEncoder) -> list[torch.Tensor]:
    enc.eval()  # parametrised weights as an eval forward uses them
    mats = [layer.weight.detach().double() for layer in enc.linears]
    mats[0] = mats[0] * enc.input_scale.double()
    return mats


def conv_matrix(kernel: torch.Tensor, rows: int, cols: int, circular: bool = False):
    """The explicit matrix of a 3 x 3 conv (zero or circular padding) on rows x cols."""
    def apply(x):
        x = x.reshape(1, kernel.shape[1], rows, cols)
        if circular:
            return F.conv2d(F.pad(x, (1, 1, 1, 1), mode="circular"), kernel).flatten()
        return F.conv2d(x, kernel, padding=1).flatten()
    x0 = torch.zeros(kernel.shape[1] * rows * cols, dtype=torch.float64)
    return torch.autograd.functional.jacobian(apply, x0)


def cnn_matrices(enc: CNNEncoder) -> list[torch.Tensor]:
    enc.eval()
    mats = [conv_matrix(c.weight.detach().double(), enc.rows, enc.cols) for c in enc.convs]
    return [*mats, enc.head.weight.detach().double()]


@pytest.mark.parametrize("spectral_norm", [False, True])
@pytest.mark.parametrize("obs_dim, scale", [(2, 0.25), (S, None)])
def test_mlp_bounds_match_independent_norms(spectral_norm, obs_dim, scale):
    enc = MLPEncoder(obs_dim, 5, hidden=(16, 12), spectral_norm=spectral_norm,
                     input_scale=scale, seed=4)
    mats = mlp_matrices(enc)
    product = math.prod(float(torch.linalg.svdvals(a)[0]) for a in mats) / 4
    assert enc.product_lipschitz_bound() == pytest.approx(product, rel=1e-9)
    assert enc.lipschitz_bound() == pytest.approx(subset_sum_bound(mats) / 4, rel=1e-9)
    assert enc.lipschitz_bound() <= enc.product_lipschitz_bound()
    rows = [mats[-1][[0, 3]], *mats[:-1][::-1]][::-1]
    assert enc.lipschitz_bound([0, 3]) == pytest.approx(subset_sum_bound(rows) / 4, rel=1e-9)


@pytest.mark.parametrize("spectral_norm", [False, True])
def test_cnn_bounds_match_independent_norms(spectral_norm, monkeypatch):
    enc = CNNEncoder(rows=5, cols=4, dim=3, channels=(4, 6), spectral_norm=spectral_norm,
                     seed=5)
    mats = cnn_matrices(enc)
    exact = [float(torch.linalg.svdvals(a)[0]) for a in mats]
    assert enc.layer_norms() == pytest.approx(exact, rel=1e-9)
    assert enc.product_lipschitz_bound() == pytest.approx(math.prod(exact) / 4, rel=1e-9)
    assert enc.lipschitz_bound() == pytest.approx(subset_sum_bound(mats) / 4, rel=1e-9)
    # too big to materialise: FFT bounds per conv and products across convs, still >= exact
    monkeypatch.setattr(learned_module, "EXACT_NORM_MAX_ENTRIES", 0)
    assert enc.lipschitz_bound() >= subset_sum_bound(mats) / 4 * (1 - 1e-9)
    assert enc.product_lipschitz_bound() >= math.prod(exact) / 4 * (1 - 1e-9)


def test_conv_norm_bound_is_the_circular_norm_on_the_smallest_torus():
    gen = torch.Generator().manual_seed(0)
    for rows, cols, c_out, c_in in [(5, 5, 4, 3), (3, 6, 2, 5), (1, 4, 3, 2)]:
        kernel = torch.randn(c_out, c_in, 3, 3, generator=gen, dtype=torch.float64)
        bound = conv_operator_norm_bound(kernel, rows, cols)
        circular = conv_matrix(kernel, max(rows + 1, 3), max(cols + 1, 3), circular=True)
        assert bound == pytest.approx(float(torch.linalg.svdvals(circular)[0]), rel=1e-9)
        exact = float(torch.linalg.svdvals(conv_matrix(kernel, rows, cols))[0])
        assert exact <= bound * (1 + 1e-12)
        # and never above the reshaped-kernel bound 3 * ||K [C_out, C_in * 9]||
        assert bound <= 3 * float(torch.linalg.svdvals(kernel.flatten(1))[0]) * (1 + 1e-9)


def test_spectral_norm_keeps_layer_norms_near_one():
    mlp = MLPEncoder(S, 8, spectral_norm=True, seed=0)
    cnn = CNNEncoder(rows=5, cols=5, dim=8, spectral_norm=True, seed=0)
    layers = [*mlp.linears, *cnn.convs, cnn.head]

    def norms():  # the normalised weight; a conv's as its [C_out, C_in * 9] matrix
        return [float(torch.linalg.svdvals(effective_weight(la).double().flatten(1))[0])
                for la in layers]

    # the power-iteration estimate sigma_hat <= sigma, so W / sigma_hat has norm >= 1
    assert all(1 - 1e-6 <= n <= 1.05 for n in norms())
    mlp.train()
    cnn.train()
    gen = torch.Generator().manual_seed(0)
    for _ in range(50):  # each train-mode forward runs one power iteration
        mlp(torch.rand(4, S, generator=gen))
        cnn(torch.rand(4, 3, 5, 5, generator=gen))
    assert all(n <= 1.01 for n in norms())
    # the conv operators themselves: at most 3 (sqrt of the kernel area) times that
    for conv, n in zip(cnn.convs, cnn.layer_norms(), strict=False):
        assert n <= 3 * float(torch.linalg.svdvals(effective_weight(conv).flatten(1))[0])
    # reading the bound neither runs a power iteration nor leaves the train mode
    u = [la.parametrizations.weight[0]._u.clone() for la in mlp.linears]
    mlp.lipschitz_bound()
    assert mlp.training and all(p.parametrizations.weight[0].training for p in mlp.linears)
    for la, before in zip(mlp.linears, u, strict=True):
        assert torch.equal(la.parametrizations.weight[0]._u, before)


@pytest.mark.parametrize("case", ["mlp_coords", "mlp_coords_sn", "mlp_one_hot",
                                  "mlp_one_hot_sn", "cnn_image", "cnn_image_sn"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_certified_bound_within_10x_of_empirical(case, seed):
    args, options, domain = CASES[case]
    fm = make_features(*args, GRID, **{**options, "seed": seed})
    emp = empirical_lipschitz(fm, domain, seed=seed)
    assert emp <= fm.lipschitz_bound() <= 10 * emp


def test_seeds_reproducible_and_global_rng_untouched():
    for make in (lambda seed: MLPEncoder(2, 4, seed=seed, spectral_norm=True),
                 lambda seed: CNNEncoder(rows=5, cols=5, dim=4, seed=seed)):
        state = torch.get_rng_state()
        a, b, c = make(7), make(7), make(8)
        assert torch.equal(torch.get_rng_state(), state)
        for (ka, va), (kb, vb) in zip(a.state_dict().items(), b.state_dict().items(),
                                      strict=True):
            assert ka == kb and torch.equal(va, vb)
        assert not all(torch.equal(va, vc) for va, vc in
                       zip(a.state_dict().values(), c.state_dict().values(), strict=True))
        assert all(p.dtype == torch.float32 for p in a.parameters())


def test_frozen():
    enc = MLPEncoder(2, 3, spectral_norm=True, seed=0)
    assert enc.frozen() is enc
    assert not enc.training and not any(p.requires_grad for p in enc.parameters())
    before = enc.lipschitz_bound()
    enc(torch.rand(5, 2))
    assert enc.lipschitz_bound() == before


def test_encoder_input_errors():
    with pytest.raises(ValueError, match=r"coords \[..., 2\]"):
        MLPEncoder(2, 3)(torch.zeros(4, 3))
    with pytest.raises(ValueError, match="image"):
        CNNEncoder(rows=5, cols=5, dim=3)(torch.zeros(3, 4, 5))
    with pytest.raises(ValueError, match="seed"):
        MLPEncoder(2, 3, seed=-1)
    with pytest.raises(ValueError, match="obs_mode"):
        MLPEncoder(2, 3, obs_mode="image")
    with pytest.raises(ValueError, match="dim"):
        CNNEncoder(rows=5, cols=5, dim=0)
