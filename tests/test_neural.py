"""Neural SAMM-IRL over learned encoders, and self-supervised pretraining."""

import pytest
import torch

from neural_samm.adversaries import RandomAdversary
from neural_samm.features import MLPEncoder, PaperGridFeatures, feature_table
from neural_samm.features.pretrain import pretrain
from neural_samm.irl import samm_irl
from neural_samm.irl.neural import _joint_update, neural_samm_irl, shown_occupancy
from neural_samm.rl import best_response
from neural_samm.samdp import feature_expectations, occupancy_dense, paper_grid

W_TRUE = torch.tensor([0.68, 0.34, 0.34, -0.51, -0.17], dtype=torch.float64)


@pytest.fixture(scope="module")
def setup():
    grid = paper_grid()
    samdp = grid.build()
    kernel = RandomAdversary().attack(samdp)
    phi = feature_table(PaperGridFeatures(grid), grid)
    expert = best_response(samdp, phi @ W_TRUE, kernel, reward_on="believed")
    obs = grid.observe(torch.arange(samdp.num_states), "coords")
    return grid, samdp, kernel, phi, expert, obs


def test_shown_occupancy_gives_the_believed_expectations(setup):
    """b(o) = sum_s d(s) nu(o|s): b . phi equals Eq. 11's mu~ (dense oracle)."""
    _, samdp, kernel, phi, expert, _ = setup
    b = shown_occupancy(samdp, expert.policy, kernel)
    d = occupancy_dense(samdp, expert.policy, kernel)
    assert torch.allclose(b, kernel.dense().T @ d, atol=1e-9)
    mu = feature_expectations(samdp, expert.policy, phi, kernel, dense=True).believed
    assert torch.allclose(b @ phi, mu, atol=1e-9)


def test_frozen_encoder_is_samm_on_its_feature_table(setup):
    _, samdp, kernel, _, expert, obs = setup
    enc = MLPEncoder(2, 6, seed=0, input_scale=0.25).frozen()
    b_E = shown_occupancy(samdp, expert.policy, kernel)
    out = neural_samm_irl(samdp, enc, obs, b_E, adversary_kernel=kernel, iterations=5,
                          qp="projection")
    with torch.no_grad():
        table = enc(obs).double()
    ref = samm_irl(samdp, table, b_E @ table, adversary_kernel=kernel, iterations=5,
                   qp="projection")
    assert torch.allclose(out.features, table)
    assert torch.allclose(out.w, ref.w, atol=1e-10)
    assert torch.allclose(out.recovered_reward, table @ ref.w, atol=1e-10)


def test_joint_update_raises_the_robust_margin(setup):
    """The joint step ascends min_j w.(mu~_E - mu~_j) - 2 H L delta."""
    _, samdp, kernel, _, expert, obs = setup
    enc = MLPEncoder(2, 6, seed=1, input_scale=0.25)
    b_E = shown_occupancy(samdp, expert.policy, kernel)
    uniform = torch.full((samdp.num_states, 4), 0.25, dtype=torch.float64)
    shown = shown_occupancy(samdp, uniform, kernel).unsqueeze(0)
    w = torch.nn.functional.normalize(torch.randn(6, dtype=torch.float64), dim=0)

    def objective() -> float:
        with torch.no_grad():
            phi = enc(obs).double()
            margin = float(((b_E - shown) @ phi @ w).min())
            # the certified bound, recomputed here from the exact layer norms
            bound = 0.25 * 0.25 * torch.prod(torch.tensor(
                [float(torch.linalg.svdvals(m.weight.double())[0]) for m in enc.modules()
                 if isinstance(m, torch.nn.Linear)]))
        assert float(bound) >= enc.lipschitz_bound() - 1e-9
        return margin - 2 * 10.0 * float(bound) * 0.1

    before = objective()
    after_reported = _joint_update(enc, obs, b_E, shown, w, horizon=10.0, delta=0.1,
                                   steps=40, lr=1e-2)
    after = objective()
    assert after > before
    assert after_reported == pytest.approx(after, rel=1e-5)


def test_joint_run_reports_a_consistent_reward(setup):
    _, samdp, kernel, _, expert, obs = setup
    enc = MLPEncoder(2, 6, seed=2, input_scale=0.25)
    b_E = shown_occupancy(samdp, expert.policy, kernel)
    out = neural_samm_irl(samdp, enc, obs, b_E, adversary_kernel=kernel, iterations=4,
                          joint=True, joint_steps=5)
    assert len(out.joint_objective) >= 1
    with torch.no_grad():
        table = enc(obs).double()
    assert torch.allclose(out.features, table)  # the refit uses the final encoder
    assert torch.allclose(out.recovered_reward, table @ out.w)


def test_autoencoder_pretraining_lowers_reconstruction_error(setup):
    grid, samdp, *_ = setup
    obs = grid.observe(torch.arange(samdp.num_states), "one_hot")
    enc = MLPEncoder(samdp.num_states, 8, obs_mode="one_hot", seed=0)
    res = pretrain(enc, "autoencoder", obs, steps=200, batch_size=25)
    assert float(res.losses[-20:].mean()) < 0.5 * float(res.losses[:5].mean())
    with pytest.raises(ValueError, match="pretrain objective must be one of"):
        pretrain(enc, "contrastive", obs)
    with pytest.raises(ValueError, match="needs next_obs and actions"):
        pretrain(enc, "dynamics", obs)


def test_neighbourhood_targets_match_a_direct_window_crop():
    """The window of static channels (+ inside mask) around the agent, by explicit loops."""
    from neural_samm.features.pretrain import neighbourhood_targets

    grid = paper_grid()
    img = grid.observe(torch.arange(grid.num_states), "image")
    r = 2
    got = neighbourhood_targets(img, r).reshape(grid.num_states, 3, 2 * r + 1, 2 * r + 1)
    danger = set(grid.danger)
    for s in range(grid.num_states):
        row, col = divmod(s, grid.cols)
        for i in range(2 * r + 1):
            for j in range(2 * r + 1):
                rr, cc = row + i - r, col + j - r
                inside = 0 <= rr < grid.rows and 0 <= cc < grid.cols
                want = [float(inside and (rr, cc) == tuple(grid.goal)),
                        float(inside and (rr, cc) in danger), float(inside)]
                assert got[s, :, i, j].tolist() == want
    with pytest.raises(ValueError, match="radius must be an int >= 0"):
        neighbourhood_targets(img, -1)


def test_presence_targets_are_the_objectworld_distance_indicators():
    """On an objectworld, the colour channels' presence at radius k is [d_c(s) <= k]."""
    from neural_samm.features.pretrain import presence_targets
    from neural_samm.samdp import random_objectworld

    world = random_objectworld(8, 8, 5, 2, seed=1)
    img = world.observe(torch.arange(world.num_states), "image")
    n_static = img.shape[1]  # channels 1.. plus the inside mask
    got = presence_targets(img, 3).reshape(world.num_states, 4, n_static)
    dist = world.nearest_distance()  # [S, n_colours] Chebyshev distances
    for k in range(4):
        for c in range(world.n_colours):
            want = (dist[:, c] <= k).float()
            assert torch.equal(got[:, k, 2 + c], want)  # channels: goal, danger, colours
    assert torch.equal(got[:, :, -1], torch.ones(world.num_states, 4))  # agent is inside


def test_local_cnn_encoder_reads_the_agent_cell_of_its_conv():
    """phi = sigmoid(W relu(conv(img))[agent] + b), checked by an explicit window sum."""
    from neural_samm.features.learned import LocalCNNEncoder

    grid = paper_grid()
    img = grid.observe(torch.arange(grid.num_states), "image")
    enc = LocalCNNEncoder(in_channels=3, rows=5, cols=5, dim=4, channels=(6,), kernel=5,
                          seed=0)
    with torch.no_grad():
        got = enc(img)
        k, b = enc.convs[0].weight, enc.convs[0].bias
        padded = torch.nn.functional.pad(img, (2, 2, 2, 2))
        for s in range(grid.num_states):
            row, col = divmod(s, grid.cols)
            window = padded[s, :, row:row + 5, col:col + 5]
            h = torch.relu((k * window).sum((1, 2, 3)) + b)
            want = torch.sigmoid(enc.head(h))
            assert torch.allclose(got[s], want, atol=1e-5)
    assert enc.lipschitz_bound() is None
    assert got.min() >= 0 and got.max() <= 1
    with pytest.raises(ValueError, match="kernel must be odd"):
        LocalCNNEncoder(rows=5, cols=5, dim=2, kernel=4)


def test_presence_pretraining_lowers_its_loss():
    from neural_samm.features.learned import LocalCNNEncoder

    grid = paper_grid()
    img = grid.observe(torch.arange(grid.num_states), "image")
    enc = LocalCNNEncoder(rows=5, cols=5, dim=8, seed=0)
    res = pretrain(enc, "presence", img, steps=200, batch_size=25)
    assert float(res.losses[-20:].mean()) < 0.5 * float(res.losses[:5].mean())


def test_joint_update_head_only_and_anchor(setup):
    """joint_params='head' moves only the last Linear; the reported objective includes the
    anchor term anchor * mean_s ||phi(s) - phi0(s)||^2, recomputed here."""
    _, samdp, kernel, _, expert, obs = setup
    enc = MLPEncoder(2, 6, seed=3, input_scale=0.25)
    b_E = shown_occupancy(samdp, expert.policy, kernel)
    uniform = torch.full((samdp.num_states, 4), 0.25, dtype=torch.float64)
    shown = shown_occupancy(samdp, uniform, kernel).unsqueeze(0)
    w = torch.nn.functional.normalize(torch.randn(6, dtype=torch.float64), dim=0)
    before = [p.detach().clone() for p in enc.parameters()]
    with torch.no_grad():
        phi0 = enc(obs)
    reported = _joint_update(enc, obs, b_E, shown, w, horizon=10.0, delta=0.1, steps=10,
                             lr=1e-2, anchor=2.0, anchor_table=phi0, params="head")
    head = {id(p) for p in enc.linears[-1].parameters()}
    for p, p0 in zip(enc.parameters(), before, strict=True):
        assert torch.equal(p, p0) != (id(p) in head)
    with torch.no_grad():
        phi = enc(obs).double()
        margin = float(((b_E - shown) @ phi @ w).min())
        bound = 0.25 * 0.25 * torch.prod(torch.tensor(
            [float(torch.linalg.svdvals(m.weight.double())[0]) for m in enc.linears]))
        drift = float((phi - phi0.double()).pow(2).sum(-1).mean())
    assert reported == pytest.approx(margin - 2 * 10.0 * float(bound) * 0.1 - 2.0 * drift,
                                     rel=1e-4, abs=1e-6)
    with pytest.raises(ValueError, match="joint_params must be all or head"):
        _joint_update(enc, obs, b_E, shown, w, horizon=10.0, delta=0.1, steps=1, lr=1e-2,
                      params="conv")
