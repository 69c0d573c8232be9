"""The kind registry: a new adversary kind is one class and one registration line.

A toy kind registered here (it shows the last state of B(s)) must show up everywhere a
user meets adversary kinds: ``make_adversary``, the expert job, a TorchRL environment (its
grid face comes from its tabular kernel) and, with the config schema, ``neural-samm irl``.
Its kernel is checked against a kernel built by hand from the grid's perturbation sets.
"""

from __future__ import annotations

import pytest
import torch
from torchrl.envs import TransformedEnv

from neural_samm.adversaries import Adversary, kinds_for, make_adversary
from neural_samm.registry import ADVERSARIES, Registry, UnknownKindError
from neural_samm.samdp import PerturbationKernel, paper_grid
from neural_samm.samdp.torch_env import GridEnv


class LastShift(Adversary):
    """Shows the last state of B(s) (a deterministic kernel that ignores the agent)."""

    name = "last_shift"
    summary = "the last state of B(s)"

    def _attack(self, samdp, **_):
        j = torch.arange(samdp.perturb_set.shape[1]).masked_fill(~samdp.perturb_mask, -1)
        last = j.max(1).values  # the last valid entry of B(s) (the mask is not a prefix)
        return PerturbationKernel.deterministic(
            samdp.perturb_set.gather(1, last.unsqueeze(1)).squeeze(1))


@pytest.fixture
def toy_kind():
    ADVERSARIES.register("last_shift", LastShift)
    yield "last_shift"
    ADVERSARIES.unregister("last_shift")


def hand_kernel(grid) -> torch.Tensor:
    """The last entry of B(s), rebuilt from the cell coordinates (s, then shifts up, down,
    left, right of radius 1, clipped, first occurrence kept; the goal unperturbed)."""
    shown = []
    for s in range(grid.num_states):
        r, c = divmod(s, grid.cols)
        cands = [s]
        for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
            cands.append(min(max(r + dr, 0), grid.rows - 1) * grid.cols
                         + min(max(c + dc, 0), grid.cols - 1))
        seen = list(dict.fromkeys(cands))
        shown.append(s if s == grid.goal_state else seen[-1])
    return torch.tensor(shown)


def test_registry_basics():
    reg = Registry("shape")
    reg.register("square", int)
    assert reg.names() == ("square",) and reg["square"] is int and "square" in reg
    with pytest.raises(UnknownKindError, match="shape must be one of square; got 'squar'; "
                                               "did you mean 'square'"):
        reg["squar"]
    with pytest.raises(ValueError, match="already registered"):
        reg.register("square", float)
    with pytest.raises(ValueError, match="letters, digits and underscores"):
        reg.register("no spaces", float)
    assert reg.unregister("square") is int and len(reg) == 0


def test_builtin_kinds_are_registered_once():
    assert ADVERSARIES.names()[:5] == ("none", "uniform", "rs", "critic", "optimal")
    for name, cls in ADVERSARIES.items():
        assert cls.name == name and issubclass(cls, Adversary)
    assert kinds_for("continuous", provided=frozenset({"q_network"})) == \
        ("none", "uniform", "critic")
    assert kinds_for("grid", provided=frozenset({"q_network"})) == \
        ("none", "uniform", "rs", "critic")


def test_a_toy_kind_has_a_tabular_and_an_environment_face(toy_kind):
    grid = paper_grid()
    samdp = grid.build()
    adversary = make_adversary(toy_kind)
    expected = hand_kernel(grid)
    assert torch.equal(adversary.attack(samdp).shown_state(), expected)
    assert toy_kind in kinds_for("grid") and toy_kind not in kinds_for("continuous")
    env = TransformedEnv(GridEnv(grid, batch_size=(32,), obs_mode="coords", seed=0),
                         adversary.observation_attack(grid=grid, obs_mode="coords", seed=0))
    td = env.rollout(20, break_when_any_done=False)
    assert torch.equal(td["shown_state"], expected[td["state"]])
    torch.testing.assert_close(td["observation"], grid.observe(td["shown_state"], "coords"))
    with pytest.raises(ValueError, match="cannot attack continuous"):
        adversary.env_attack()


def test_a_toy_kind_trains_its_expert(toy_kind):
    from neural_samm.config import parse_config
    from neural_samm.jobs import build_problem
    from neural_samm.jobs.experts import train_expert
    from neural_samm.rl import best_response

    problem = build_problem(parse_config({}))
    expert = train_expert(problem, toy_kind, seed=0)
    kernel = make_adversary(toy_kind).attack(problem.samdp)
    assert torch.equal(expert.kernel.shown_state(), kernel.shown_state())
    ref = best_response(problem.samdp, problem.true_reward, kernel,
                        reward_on=problem.reward_on, seed=0)
    assert expert.value_attacked == pytest.approx(ref.value, abs=1e-9)


def test_a_toy_kind_runs_through_the_config_and_neural_samm_irl(toy_kind, tmp_path, capsys):
    import json

    from neural_samm.cli import main
    from neural_samm.config import parse_config

    cfg = parse_config({"adversary": {"kind": toy_kind}})
    assert cfg.adversary.kind == toy_kind
    out = tmp_path / "run"
    assert main(["irl", "--quiet", "--out", str(out), f"adversary.kind={toy_kind}",
                 "irl.iterations=3"]) == 0
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["adversary"] == toy_kind and metrics["iterations"] >= 1
    # the job ran the toy kind's expert and kernel: the same numbers as the pipeline by hand
    from neural_samm.jobs import build_problem
    from neural_samm.jobs.pipeline import run_experiment

    cfg = parse_config({"adversary": {"kind": toy_kind}, "irl": {"iterations": 3}})
    problem = build_problem(cfg)
    direct = run_experiment(problem, toy_kind, "samm", cfg.irl, cfg.demos, seed=cfg.seed)
    assert metrics["scc"] == pytest.approx(direct.scc, abs=1e-12)
    assert metrics["w"] == pytest.approx(direct.w.tolist(), abs=1e-12)
    assert torch.equal(direct.expert.kernel.shown_state(), hand_kernel(problem.grid))
    assert main(["irl", "--quiet", "--out", str(tmp_path / "bad"),
                 "adversary.kind=last_shfit"]) == 2
    assert "did you mean 'last_shift'" in capsys.readouterr().err
