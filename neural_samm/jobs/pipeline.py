"""One IRL experiment end to end: expert, demonstrations, IRL, evaluation.

The pipeline is consistent by construction: the expert is the best policy in the model the
learner uses (see :mod:`neural_samm.jobs.experts`), its believed feature expectations come
from the same adversary kernel, and the learner's inner solver collects the reward on the
same states (``env.reward_on``).
"""

from __future__ import annotations

import copy
import dataclasses
import math
import warnings
from dataclasses import dataclass, field

import torch
from torch import Tensor

from ..config import ConfigError, DemosConfig, ExperimentConfig, IRLConfig
from ..data import empirical_feature_expectations, sample_demonstrations
from ..eval import perturbation_radius, reward_correlation
from ..eval.evd import expected_value_difference
from ..irl import IRLResult, make_inner_solver, max_margin_irl, samm_irl
from ..irl.deep_maxent import deep_mce_irl
from ..irl.maxent import mce_irl, sa_mce_irl
from ..irl.neural import neural_samm_irl, shown_occupancy
from ..rl import PolicyResult, evaluate
from ..rng import isolated, round_seed
from ..samdp import feature_expectations
from .build import Problem, single_threaded
from .experts import Expert, train_expert

__all__ = ["Outcome", "expert_feature_expectations", "expert_from_model", "expert_shown_occupancy",
           "run_experiment", "run_method", "with_transfer"]


@dataclass(frozen=True)
class Outcome:
    """What one (adversary, method, seed) run measured.

    Attributes:
        adversary, method, seed: the cell.
        expert: the expert and its adversary.
        expert_mu: ``[k]`` the mu~_E the learner was given.
        result: the IRL run's history.
        w: ``[k]`` recovered weights (the config's ``irl.select``).
        recovered_reward: ``[S]`` phi w.
        scc, pcc: Spearman and Pearson correlation of recovered and true rewards.
        feature_gap: ||mu~_E - mu~|| of the selected policy.
        expert_value, learner_value: E_P0 V of the true reward under the expert's
            adversary, for the expert and the learner's selected policy.
        evd, evd_clean: the normalised expected value difference of the recovered reward
            under the expert's adversary and clean
            (:func:`neural_samm.eval.expected_value_difference`).
        transfer: ``transfer_scc``, ``transfer_pcc``, ``transfer_evd``,
            ``transfer_evd_clean`` and ``transfer_layout`` on another layout of the family
            (:func:`transfer_outcome`; empty for one-layout envs).
        layout: the family layout index (``None`` for a one-layout env).
    """

    adversary: str
    method: str
    seed: int
    expert: Expert
    expert_mu: Tensor
    result: IRLResult
    w: Tensor
    recovered_reward: Tensor
    scc: float
    pcc: float
    feature_gap: float
    expert_value: float
    learner_value: float
    evd: float = math.nan
    evd_clean: float = math.nan
    transfer: dict = field(default_factory=dict)
    layout: int | None = None

    def metrics(self) -> dict:
        """The ``metrics.json`` fields of the ``irl`` job."""
        return {"method": self.method, "adversary": self.adversary, "seed": self.seed,
                "layout": self.layout, "scc": self.scc, "pcc": self.pcc,
                "evd": self.evd, "evd_clean": self.evd_clean, **self.transfer,
                "feature_gap": self.feature_gap,
                "iterations": self.result.iterations, "converged": self.result.converged,
                "stop_reason": self.result.stop_reason, "expert_value": self.expert_value,
                "expert_value_bound": self.expert.result.bound,
                "learner_value": self.learner_value, "w": self.w.tolist(),
                "expert_mu": self.expert_mu.tolist()}


def expert_feature_expectations(problem: Problem, expert: Expert, demos: DemosConfig, *,
                                seed: int) -> Tensor:
    """``[k]`` the expert's believed feature expectations mu~_E (Eq. 11).

    Exact (occupancy solve) for ``demos.exact``, else from ``demos.episodes`` recorded
    trajectories of ``demos.max_steps`` steps.
    """
    policy = expert.result.policy
    if demos.exact:
        return feature_expectations(problem.samdp, policy, problem.features,
                                    expert.kernel).believed
    recorded = sample_demonstrations(problem.samdp, policy, expert.kernel,
                                     episodes=demos.episodes, max_steps=demos.max_steps,
                                     seed=seed)
    goal = problem.grid.goal_state
    if not bool((recorded.state[recorded.valid] == goal).any()):
        warnings.warn(f"none of the {demos.episodes} recorded episodes reaches the goal within "
                      f"demos.max_steps={demos.max_steps} steps: the demonstrations show "
                      "nothing of the goal's reward", UserWarning, stacklevel=2)
    return empirical_feature_expectations(recorded, problem.features)[1]


def expert_shown_occupancy(problem: Problem, expert: Expert, demos: DemosConfig, *,
                           seed: int) -> Tensor:
    """``[S]`` b_E(o) = sum_s d_E(s) nu(o | s), the expert's discounted shown-state frequency.

    mu~_E = b_E . phi for any feature table phi, which is what joint encoder training needs.
    Exact for ``demos.exact``; else the discounted counts of the observed states of the same
    demonstrations :func:`expert_feature_expectations` records (same seed), per episode.
    """
    policy = expert.result.policy
    if demos.exact:
        return shown_occupancy(problem.samdp, policy, expert.kernel)
    recorded = sample_demonstrations(problem.samdp, policy, expert.kernel,
                                     episodes=demos.episodes, max_steps=demos.max_steps,
                                     seed=seed)
    eye = torch.eye(problem.samdp.num_states, dtype=torch.float64)
    return empirical_feature_expectations(recorded, eye)[1]


def _joint_samm(problem: Problem, expert: Expert, irl: IRLConfig, demos: DemosConfig, solver,
                *, seed: int, progress):
    """SAMM-IRL with the encoder trained jointly (``features.joint``; irl/neural.py)."""
    f = problem.features_config
    encoder = copy.deepcopy(problem.feature_map)  # trained here; the problem's stays as built
    b_E = expert_shown_occupancy(problem, expert, demos, seed=seed)
    flat = problem.observations.reshape(problem.samdp.num_states, -1)
    delta = perturbation_radius(problem.samdp, expert.kernel, flat)
    out = neural_samm_irl(problem.samdp, encoder, problem.observations, b_E,
                          adversary_kernel=expert.kernel, inner=irl.inner, solver=solver,
                          qp=irl.qp, select=irl.select, reward_on=problem.reward_on,
                          iterations=irl.iterations, tol=irl.tol, joint=True,
                          joint_steps=f.joint_steps, joint_lr=f.joint_lr, delta=delta,
                          seed=seed, progress=progress)
    return out, out.features


def _maxent(problem: Problem, expert: Expert, expert_mu: Tensor, method: str,
            irl: IRLConfig, demos: DemosConfig, *, seed: int):
    """MCE IRL (the clean soft expert, mu~_E read as actual expectations, as Max-Margin IRL
    reads it) or SA-MCE IRL (the soft policy fed the expert's adversary, believed
    expectations); the learner's expectations exact or sampled as SAMM-IRL's, by
    ``demos`` (irl/maxent.py). The samples use SAMM-IRL's first-round stream, not the
    demonstrations' (``seed``)."""
    expectations = "exact" if demos.exact else "sampled"
    common = dict(temperature=irl.temperature, iterations=irl.mce_steps, tol=irl.tol,
                  expectations=expectations, episodes=demos.episodes or 500,
                  max_steps=demos.max_steps or 100,
                  seed=round_seed(seed, 1))
    if method == "mce":
        res = mce_irl(problem.samdp, problem.features, expert_mu, **common)
    else:
        res = sa_mce_irl(problem.samdp, problem.features, expert_mu, expert.kernel,
                         reward_on=problem.reward_on, **common)
    return res.as_irl_result(expert_mu, {"temperature": irl.temperature,
                                         "reward_on": problem.reward_on,
                                         "expectations": expectations})


def _deep_maxent(problem: Problem, expert: Expert, method: str, irl: IRLConfig,
                 demos: DemosConfig, *, seed: int):
    """MCE / SA-MCE IRL with the encoder trained through the visitation gradient
    (``features.joint``; Deep MaxEnt IRL, irl/deep_maxent.py)."""
    encoder = copy.deepcopy(problem.feature_map)  # trained here; the problem's stays as built
    b_E = expert_shown_occupancy(problem, expert, demos, seed=seed)
    res, table = deep_mce_irl(problem.samdp, encoder, problem.observations, b_E,
                              expert.kernel, believed=method == "sa_mce",
                              temperature=irl.temperature, reward_on=problem.reward_on,
                              encoder_lr=problem.features_config.joint_lr,
                              iterations=irl.mce_steps, tol=irl.tol)
    result = res.as_irl_result(b_E @ table, {"temperature": irl.temperature,
                                             "reward_on": problem.reward_on, "joint": True})
    return dataclasses.replace(result, features=table), table


def run_method(problem: Problem, expert: Expert, expert_mu: Tensor, method: str,
               irl: IRLConfig, demos: DemosConfig, *, seed: int, progress=None,
               evd: bool = True) -> Outcome:
    """Run SAMM-IRL, Max-Margin IRL, MCE or SA-MCE IRL against a trained expert and
    evaluate it (with
    ``evd``, also the expected value difference of the recovered reward: two best
    responses and two value iterations more).

    The learner works on ``problem.features``; with ``features.joint`` SAMM-IRL (jointly,
    irl/neural.py) and MCE / SA-MCE IRL (Deep MaxEnt, through the visitation gradient,
    irl/deep_maxent.py) also train a copy of the encoder (``problem.feature_map``) and the
    reward is recovered on the trained encoder's table. Max-Margin IRL always uses the table
    as given.
    """
    kwargs = dict(qp=irl.qp, select=irl.select, iterations=irl.iterations, tol=irl.tol,
                  seed=seed, reward_on=problem.reward_on, progress=progress,
                  expectations="exact" if demos.exact else "sampled",
                  episodes=demos.episodes or 500, max_steps=demos.max_steps or 100)
    features = problem.features
    if method == "samm":
        solver = make_inner_solver(problem.samdp, irl.inner, solver=irl.solver,
                                   reward_on=problem.reward_on, restarts=irl.inner_restarts,
                                   steps=irl.inner_steps, seed=seed)
    if method == "samm" and problem.features_config.joint:
        result, features = _joint_samm(problem, expert, irl, demos, solver, seed=seed,
                                       progress=progress)
    elif method == "samm":
        result = samm_irl(problem.samdp, problem.features, expert_mu,
                          adversary_kernel=expert.kernel, inner=irl.inner, solver=solver,
                          adversary=problem.adversary(expert.adversary),
                          adversary_mode=irl.adversary_mode, **kwargs)
    elif method == "max_margin":
        solver = make_inner_solver(problem.samdp, "clean", solver=irl.solver, seed=seed)
        result = max_margin_irl(problem.samdp, problem.features, expert_mu, solver=solver,
                                **kwargs)
    elif method in ("mce", "sa_mce") and problem.features_config.joint:
        result, features = _deep_maxent(problem, expert, method, irl, demos, seed=seed)
        expert_mu = result.expert_mu
    elif method in ("mce", "sa_mce"):
        result = _maxent(problem, expert, expert_mu, method, irl, demos, seed=seed)
    else:
        raise ValueError(f"irl.method must be samm, max_margin, mce or sa_mce; got "
                         f"{method!r}")
    w = result.w
    recovered = features @ w
    corr = reward_correlation(problem.true_reward, recovered)
    learner_value = evaluate(problem.samdp, result.policy, problem.true_reward, expert.kernel,
                             reward_on=problem.reward_on).value
    loss = (expected_value_difference(problem.samdp, problem.true_reward, recovered,
                                      expert.kernel, reward_on=problem.reward_on, seed=seed)
            if evd else None)
    return Outcome(adversary=expert.adversary, method=method, seed=seed, expert=expert,
                   expert_mu=expert_mu, result=result, w=w, recovered_reward=recovered,
                   scc=corr.scc, pcc=corr.pcc, feature_gap=result.final_distance,
                   expert_value=expert.value_attacked, learner_value=learner_value,
                   evd=math.nan if loss is None else loss.evd,
                   evd_clean=math.nan if loss is None else loss.evd_clean,
                   layout=problem.layout)


def expert_from_model(cfg: ExperimentConfig, problem: Problem, model_dir
                      ) -> tuple[Expert, Tensor]:
    """The expert of a model directory (``neural-samm train-expert``) and its mu~_E.

    The expert is the model's observation policy under the adversary kernel it acted under
    (``adversary_kernel.pt``); mu~_E is Eq. 11 estimated from its recorded demonstrations
    (``demos.pt``: true and shown states) on the learner's features.

    Raises:
        ConfigError: the model is not a grid model, or its world (the whole ``env`` section,
            the true reward) or its adversary differs from ``cfg``'s (one line naming
            ``demos.source``; a ``ValueError``, as before).
    """
    from ..config import config_to_dict, parse_config
    from .deep_expert import load_deep_expert

    loaded = load_deep_expert(model_dir)
    where = f"demos.source {str(model_dir)!r}"

    def refuse(why: str) -> ConfigError:  # a model that does not fit this config: exit 2
        return ConfigError([f"{where}{why}"], cfg.name)

    if loaded.policy is None:
        raise refuse(": not a grid model (no policy.pt); tabular IRL needs a grid expert")
    # through the schema, so a card written with an older spelling compares as it reads now
    their_cfg = parse_config(loaded.card["config"])
    theirs, ours = config_to_dict(their_cfg), config_to_dict(cfg)
    for key in sorted(set(theirs["env"]) | set(ours["env"])):
        if theirs["env"].get(key) != ours["env"].get(key):
            raise refuse(f" was trained on another world: env.{key} is "
                         f"{theirs['env'].get(key)!r} there, {ours['env'].get(key)!r} here")
    for key in ("true_weights",):
        if theirs[key] != ours[key]:
            raise refuse(f" was trained on another reward: {key} is {theirs[key]!r} there, "
                         f"{ours[key]!r} here")
    their_truth = their_cfg.features.resolved_true_kind(their_cfg.env)
    if their_truth != cfg.features.resolved_true_kind(cfg.env):
        raise refuse(f" was trained on another reward: its true reward is on {their_truth!r} "
                     "features")
    their_kind = theirs["adversary"]["kind"]
    if their_kind != cfg.adversary.kind:
        raise refuse(f" was trained against the {their_kind!r} adversary; set "
                     f"adversary.kind: {their_kind}")
    if abs(loaded.demos.gamma - problem.samdp.gamma) > 1e-12:
        raise refuse(f": its demonstrations are discounted with gamma {loaded.demos.gamma}, "
                     f"the world with {problem.samdp.gamma}")
    recorded = loaded.card.get("metrics", {}).get("adversary")
    if recorded != their_kind:
        raise refuse(f": card.yaml's metrics.adversary {recorded!r} differs from its config's "
                     f"adversary.kind {their_kind!r}")
    _check_demos_in_world(problem.samdp.to("cpu"), loaded.demos, where)  # the files' device
    samdp, reward, reward_on = problem.samdp, problem.true_reward, problem.reward_on
    dev = problem.device  # the model's tables join the problem's (neural_samm.devices)
    policy = loaded.policy.to(device=dev, dtype=torch.float64)
    kernel = loaded.kernel.to(dev)
    values = evaluate(samdp, policy, reward, kernel, reward_on=reward_on)
    result = PolicyResult(policy=policy, value=values.value, values=values.v,
                          method="dqn")
    expert = Expert(adversary=loaded.card["metrics"]["adversary"], result=result,
                    kernel=kernel, value_attacked=values.value,
                    value_clean=evaluate(samdp, policy, reward).value,
                    value_worst=float("nan"))
    mu_E = empirical_feature_expectations(loaded.demos.to(dev), problem.features)[1]
    return expert, mu_E


def _check_demos_in_world(samdp, demos, where: str) -> None:
    """Refuse recorded states outside the world or shown states outside B(true state)."""
    valid = demos.valid.bool()
    state, shown = demos.state[valid].long(), demos.observed[valid].long()
    S = samdp.num_states
    for name, t in (("state", state), ("observed", shown)):
        if t.numel() and (int(t.min()) < 0 or int(t.max()) >= S):
            raise ValueError(f"{where}: demos.pt {name} holds states outside [0, {S})")
    inside = ((samdp.perturb_set[state] == shown.unsqueeze(-1))
              & samdp.perturb_mask[state]).any(-1)
    if not bool(inside.all()):
        k = int((~inside).nonzero()[0, 0])
        raise ValueError(f"{where}: demos.pt shows state {int(shown[k])} at true state "
                         f"{int(state[k])}, outside its perturbation set B(s); the "
                         "demonstrations do not belong to this world")


def run_experiment(problem: Problem, adversary: str, method: str, irl: IRLConfig,
                   demos: DemosConfig, *, seed: int, expert_solver: str = "exact",
                   progress=None) -> Outcome:
    """Train the expert of ``adversary``, record its mu~_E and run one IRL method (on one
    torch thread: :func:`~neural_samm.jobs.build.single_threaded`)."""
    with single_threaded(), isolated(seed):
        expert = train_expert(problem, adversary, seed=seed, solver=expert_solver)
        mu_E = expert_feature_expectations(problem, expert, demos, seed=seed)
        return run_method(problem, expert, mu_E, method, irl, demos, seed=seed,
                          progress=progress)


def with_transfer(cfg: ExperimentConfig, problem: Problem, outcome: Outcome) -> Outcome:
    """``outcome`` with its transfer metrics (:func:`~neural_samm.jobs.transfer.transfer_outcome`)
    when the run is on a family layout."""
    from .transfer import transfer_outcome

    with single_threaded():
        extra = transfer_outcome(cfg, problem, outcome.w, outcome.adversary, seed=outcome.seed)
    return dataclasses.replace(outcome, transfer=extra) if extra else outcome
