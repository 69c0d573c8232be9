"""Layout families, the pretrain / tune / report split, EVD, transfer and determinism.

Numbers are checked against independent computations: layouts against their spec by
counting, reachability by breadth-first search on the transition table, EVD on a
three-cell corridor worked by hand, transfer with the true weights on the true features
(where it must be perfect), and runs repeated at another thread count.
"""

from __future__ import annotations

import math
from collections import deque

import pytest
import torch

from neural_samm.config import ConfigError, parse_config
from neural_samm.eval import expected_value_difference, transfer_metrics
from neural_samm.features import PaperGridFeatures, feature_table
from neural_samm.samdp import GridWorld
from neural_samm.samdp.families import GridFamily, LayoutSplit, ObjectWorldFamily

W_STAR = torch.tensor([0.68, 0.34, 0.34, -0.51, -0.17], dtype=torch.float64)


def reachable(samdp, start: int) -> set[int]:
    """States reachable from ``start`` by breadth-first search over positive transitions."""
    seen, todo = {start}, deque([start])
    while todo:
        s = todo.popleft()
        for a in range(samdp.num_actions):
            for nxt, p in zip(samdp.next_state[s, a].tolist(), samdp.prob[s, a].tolist(),
                              strict=True):
                if p > 0 and nxt not in seen:
                    seen.add(nxt)
                    todo.append(nxt)
    return seen


@pytest.mark.parametrize("index", [0, 7, 1000, 2019])
def test_grid_family_layouts_are_seeded_and_valid(index):
    fam = GridFamily(rows=(7, 10), n_danger=(3, 6), n_initial=(2, 4))
    g = fam.layout(index)
    assert g == fam.layout(index)  # same index, same layout, in any process
    assert 7 <= g.rows <= 10 and g.cols == g.rows
    assert 3 <= len(g.danger) <= 6 and 2 <= len(g.initial) <= 4
    cells = [tuple(g.goal), *map(tuple, g.danger), *((r, c) for r, c, _ in g.initial)]
    assert len(set(cells)) == len(cells)  # goal, danger and starts distinct
    assert math.isclose(sum(p for *_, p in g.initial), 1.0, abs_tol=1e-12)
    samdp = g.build()
    for r, c, _ in g.initial:
        assert g.goal_state in reachable(samdp, g.state(r, c))
    assert fam.layout(index + 1) != g


def test_goal_placements_and_objectworld_family():
    corners = {(0, 0), (0, 9), (9, 0), (9, 9)}
    fam = GridFamily(rows=(10, 10), goal="corner")
    assert all(tuple(fam.layout(i).goal) in corners for i in range(12))
    border = GridFamily(rows=(8, 8), goal="border")
    for i in range(12):
        r, c = border.layout(i).goal
        assert r in (0, 7) or c in (0, 7)
    ow = ObjectWorldFamily(rows=(10, 12), n_objects=(6, 9), n_colours=3)
    w = ow.layout(5)
    assert 6 <= len(w.objects) <= 9 and {k for *_, k in w.objects} == {0, 1, 2}
    taken = [tuple(w.goal), *((r, c) for r, c, _ in w.initial)]
    assert not {(r, c) for r, c, _ in w.objects} & set(taken)
    with pytest.raises(ValueError, match="too few"):
        GridFamily(rows=(3, 3), n_danger=(8, 8))


def test_the_split_gives_each_layout_one_role():
    split = LayoutSplit(pretrain=(0, 10), tune=(10, 20), report=(1000, 1010))
    assert split.role_of(3) == "pretrain" and split.role_of(15) == "tune"
    assert split.role_of(1009) == "report" and split.role_of(500) is None
    split.check(range(10, 20), "tune")
    with pytest.raises(ValueError, match="are not tune layouts"):
        split.check([19, 1000], "tune")
    with pytest.raises(ValueError, match="overlap"):
        LayoutSplit(pretrain=(0, 10), tune=(5, 20), report=(1000, 1010))
    with pytest.raises(ConfigError, match=r"layouts\.report: .* overlaps layouts\.tune"):
        parse_config({"env": {"kind": "grid_family"},
                      "layouts": {"tune": [20, 40], "report": [30, 50]}})


def test_tuning_touches_no_report_layout(tmp_path, monkeypatch):
    """A tuning ablation with an encoder trained across layouts: the encoder reads only
    pretrain layouts, the cells and their transfer targets only tune layouts."""
    from neural_samm.jobs.ablate import ablate

    seen: list[int] = []
    real = GridFamily.layout

    def spy(self, index):
        seen.append(index)
        return real(self, index)

    monkeypatch.setattr(GridFamily, "layout", spy)
    cfg = parse_config({
        "name": "split", "env": {"kind": "grid_family"},
        "layouts": {"pretrain": [0, 2], "tune": [20, 22], "report": [1000, 1002],
                    "use": "tune", "rows": [7, 7]},
        "irl": {"iterations": 4},
        "ablate": {"feature_sets": [{"kind": "learned", "encoder": "coord", "dim": 3,
                                     "pretrain": "rewards", "pretrain_steps": 3}],
                   "adversaries": ["uniform"], "methods": ["samm"], "seeds": 1}})
    result = ablate(cfg, tmp_path / "run", workers=1, progress=False)
    assert not result.failures and {c["layout"] for c in result.cells} == {20, 21}
    assert {c["transfer_layout"] for c in result.cells} == {20, 21}
    assert set(seen) == {0, 1, 20, 21}  # pretrain layouts for the encoder, tune for the cells
    assert not set(seen) & set(range(1000, 1002))


def test_evd_on_a_corridor_worked_by_hand():
    # 1 x 3 corridor, start (0, 0), absorbing goal (0, 2), gamma 0.5, deterministic moves.
    # True reward [0, 0, 1]: the optimal policy walks right; V(goal) = 1 / (1 - 0.5) = 2,
    # V(middle) = 0.5 * 2 = 1, V(start) = 0.5 * 1 = 0.5. A recovered reward [1, 0, 0]
    # keeps the agent at the start forever: true value 0. evd = (0.5 - 0) / 0.5 = 1.
    g = GridWorld(rows=1, cols=3, goal=(0, 2), initial=((0, 0, 1.0),), gamma=0.5,
                  perturb_radius=0, perturb_goal=True)
    samdp = g.build()
    true = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
    e = expected_value_difference(samdp, true, torch.tensor([1.0, 0.0, 0.0]))
    assert e.optimal_value_clean == pytest.approx(0.5)
    assert e.recovered_value_clean == pytest.approx(0.0)
    assert e.evd_clean == pytest.approx(1.0) and e.evd == pytest.approx(1.0)
    # the true reward itself, or any positive multiple plus a constant, loses nothing
    for r in (true, 3 * true + 7):
        assert expected_value_difference(samdp, true, r).evd_clean == pytest.approx(0.0)
    # under an adversary: both policies are best responses to the kernel
    kernel = torch.eye(3, dtype=torch.float64)
    assert expected_value_difference(samdp, true, 2 * true, kernel,
                                     reward_on="true_state").evd == pytest.approx(0.0, abs=1e-6)


def test_transfer_of_the_true_weights_is_perfect_and_of_wrong_ones_is_not():
    fam = GridFamily()
    other = fam.layout(1001)
    samdp = other.build()
    phi = feature_table(PaperGridFeatures(other), other)
    true = phi @ W_STAR
    perfect = transfer_metrics(samdp, true, phi, W_STAR)
    assert perfect.transfer_scc == pytest.approx(1.0)
    assert perfect.transfer_evd == pytest.approx(0.0, abs=1e-9)
    wrong = transfer_metrics(samdp, true, phi, -W_STAR)
    assert wrong.transfer_scc == pytest.approx(-1.0) and wrong.transfer_evd > 0.5
    with pytest.raises(ValueError, match="features must be"):
        transfer_metrics(samdp, true, phi[:, :3], W_STAR)


def test_transfer_layout_is_the_next_of_the_same_role():
    from neural_samm.jobs.transfer import transfer_layout

    cfg = parse_config({"env": {"kind": "grid_family"},
                        "layouts": {"tune": [20, 23], "report": [1000, 1003]}})
    assert [transfer_layout(cfg, i) for i in (20, 21, 22)] == [21, 22, 20]
    assert transfer_layout(cfg, 1002) == 1000
    one = parse_config({"env": {"kind": "grid_family"}, "layouts": {"report": [1000, 1001]}})
    assert transfer_layout(one, 1000) is None  # never the run's own layout


def _learned_cell_cfg():
    return parse_config({
        "name": "det", "env": {"kind": "grid_family"},
        "layouts": {"pretrain": [0, 2], "tune": [20, 22], "report": [1000, 1002],
                    "rows": [7, 7]},
        "features": {"kind": "learned", "encoder": "coord", "dim": 3, "pretrain": "rewards",
                     "pretrain_steps": 5},
        "irl": {"iterations": 5}, "ablate": {"methods": ["samm"]}})


def test_a_learned_cell_gives_the_same_numbers_at_one_and_two_threads(tmp_path):
    from neural_samm.jobs import ablate as ablate_module
    from neural_samm.jobs import encoders

    cfg = _learned_cell_cfg()
    runs = []
    before = torch.get_num_threads()
    try:
        for threads in (1, 2):
            torch.set_num_threads(threads)
            encoders._CACHE.clear()  # retrain the encoder at this thread count
            ablate_module._EXPERTS.clear()
            runs.append(ablate_module._cell(cfg, "learned", "critic", 0, 1000,
                                            str(tmp_path / f"t{threads}")))
            assert torch.get_num_threads() == threads  # restored after the cell
    finally:
        torch.set_num_threads(before)
    strip = [[{k: v for k, v in r.items() if k not in ("seconds", "_maps")} for r in run]
             for run in runs]
    assert strip[0] == strip[1]
    assert runs[0][0]["_maps"]["recovered"] == runs[1][0]["_maps"]["recovered"]


def test_learned_features_and_their_irl_run_are_the_same_at_one_and_two_threads(tmp_path):
    """build_problem's tables (the encoder's feature table, not only its training) and a
    whole run_irl are bitwise the same whatever the caller's torch thread count."""
    from neural_samm.jobs.build import build_problem
    from neural_samm.jobs.irl import run_irl

    cfg = parse_config({}, [
        "features.kind=learned", "features.encoder=mlp", "features.dim=4",
        "features.pretrain=autoencoder", "features.pretrain_steps=30",
        "features.pretrain_episodes=20", "irl.iterations=3", "env.rows=3", "env.cols=3",
        "env.goal=[2,2]", "env.danger=[[1,1]]", "env.initial=[[0,0,1.0]]"])
    problems, ws = [], []
    before = torch.get_num_threads()
    try:
        for threads in (1, 2):
            torch.set_num_threads(threads)
            problems.append(build_problem(cfg))
            ws.append(run_irl(cfg, tmp_path / f"t{threads}", progress=False).w)
            assert torch.get_num_threads() == threads  # restored afterwards
    finally:
        torch.set_num_threads(before)
    for name in ("features", "observations", "true_features", "true_reward"):
        assert torch.equal(getattr(problems[0], name), getattr(problems[1], name)), name
    assert torch.equal(ws[0], ws[1])


def test_family_configs_refuse_what_a_family_does_not_use():
    with pytest.raises(ConfigError, match=r"env\.danger: a family's layouts are generated"):
        parse_config({"env": {"kind": "grid_family", "danger": [[0, 1]]}})
    with pytest.raises(ConfigError, match=r"layouts\.index: only used with a family env"):
        parse_config({"layouts": {"index": 1000}})
    with pytest.raises(ConfigError, match=r"features\.true_kind: a family's layouts differ"):
        parse_config({"env": {"kind": "grid_family"}, "features": {"kind": "one_hot"},
                      "true_weights": [1.0]})
    with pytest.raises(ConfigError, match=r"features\.encoder: training across layouts needs"):
        parse_config({"features": {"kind": "learned", "encoder": "mlp", "pretrain": "rewards"}})


def test_coord_encoder_reads_any_layout_and_its_window_is_the_whole_image():
    """One CoordEncoder on layouts of different sizes and channel content; its fast path
    (convs on the window that reaches the agent) equals the whole-image convs."""
    from neural_samm.features import CoordEncoder
    from neural_samm.features.coord import _coordinates

    enc = CoordEncoder(in_channels=5, dim=4, seed=3)
    for g in (ObjectWorldFamily(rows=(10, 16)).layout(i) for i in (0, 1, 2)):
        obs = g.observe(torch.arange(g.num_states), "image")
        z = enc(obs)
        assert z.shape == (g.num_states, 4) and bool(((z > 0) & (z < 1)).all())
        coords = _coordinates(g.rows, g.cols, torch.float32, "cpu")
        full = enc._at_agent_full(obs.float(), coords)
        torch.testing.assert_close(enc._at_agent_windowed(obs.float(), coords), full,
                                   atol=1e-5, rtol=1e-5)
        # a non-one-hot agent channel (a mixture of two cells) takes the whole-image path
        mixed = obs[:2].clone()
        mixed[0, 0] = 0.5 * (obs[0, 0] + obs[1, 0])
        assert enc(mixed).shape == (2, 4)
    with pytest.raises(ValueError, match="reads image"):
        enc(torch.zeros(2, 3, 5, 5))


@pytest.mark.slow
def test_learned_features_hold_up_on_report_layouts():
    """The default learned features (an encoder trained across pretrain layouts on their
    known rewards through one shared readout), small: 8 pretrain layouts, 200 steps; SA-MCE
    IRL (the method paired with them) and SAMM-IRL on two report layouts x three seeds under
    the critic and the optimal adversaries. Floors (SA-MCE, every adversary): mean >= 0.85
    and every cell >= 0.75, and transfer SCC likewise; SAMM-IRL under the critic: mean >=
    0.85. The full report (docs/neural.md) has SA-MCE at 0.97 mean and 0.84 at its lowest
    cell, SAMM-IRL under the critic at 0.95; the floors sit about 0.1 below (the run is
    deterministic; the margin is for a smaller pretraining and other platforms' float
    rounding)."""
    from neural_samm.jobs.ablate import ablate

    cfg = parse_config({
        "name": "floor", "env": {"kind": "grid_family"},
        "layouts": {"pretrain": [0, 8], "tune": [20, 30], "report": [2000, 2002]},
        "ablate": {"feature_sets": [{"kind": "learned", "pretrain_steps": 200,
                                     "name": "learned"}],
                   "adversaries": ["critic", "optimal"], "methods": ["samm", "sa_mce"],
                   "seeds": 3}})
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        result = ablate(cfg, tmp, workers=2, progress=False)
    assert not result.failures

    def cells(method, adversary, key="scc"):
        return [c[key] for c in result.cells
                if c["method"] == method and c["adversary"] == adversary]

    for adversary in ("critic", "optimal"):
        for key in ("scc", "transfer_scc"):
            got = cells("sa_mce", adversary, key)
            assert len(got) == 6
            assert sum(got) / 6 >= 0.85 and min(got) >= 0.75, (adversary, key, got)
    samm = cells("samm", "critic")
    assert sum(samm) / 6 >= 0.85, samm
