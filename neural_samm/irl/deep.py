"""SAMM-IRL beyond tabular worlds: Algorithm 3 with a deep (DQN) inner solver.

The one outer loop of :mod:`neural_samm.irl.loop` (by default with Abbeel & Ng's projection
step, Eq. 30-31, and the ``closest`` rule) over any TorchRL environment; this module builds
its ``evaluate(w)``:

1. mu~^(0): believed feature expectations (Eq. 11) of a uniformly random policy, estimated
   from ``episodes`` rollouts under the fixed adversary;
2. ``evaluate(w^(i))``: train a DQN (:func:`neural_samm.rl.deep.train_dqn`, warm-started
   from the previous iteration's Q-network) on the reward r_t = w^(i) . phi(o_t) of the
   *shown* observation (:class:`FeatureReward`; the believed reward of SAMM-IRL) with the
   fixed adversary in the environment (the expert's adversary, Figure 3b), and estimate
   mu~^(i) from rollouts of its greedy policy under the same adversary;
3. the result (:class:`~neural_samm.irl.IRLResult`) reports the w, greedy ``policy`` and
   Q-network (``model``) whose mu~ came closest to mu~_E.

With ``clean=True`` the learner trains and is measured without the adversary: the
Max-Margin IRL baseline (Algorithm 1) on the same expert data. Evaluate the result by the
true return of its policy under attack (:func:`neural_samm.rl.deep.evaluate_policy`),
against the expert's and the baseline's.

Features are a callable on the tensordict entry ``feature_key`` (``"observation"`` for
vector observations such as CartPole's with :class:`~neural_samm.features.BoxRBFFeatures`;
on grids ``"shown_state"`` with a feature-table lookup), and the same entry is what
:func:`neural_samm.data.record_demonstrations` stores as ``observed``.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from tensordict import TensorDictBase
from torch import Tensor
from torchrl.envs import EnvBase, Transform

from ..adversaries.transform import append_attack
from ..data import empirical_feature_expectations, record_demonstrations
from ..rl.deep import DQNConfig, train_dqn
from ..rng import isolated
from .loop import IRLIteration, IRLResult, Iterate, max_margin_loop

__all__ = ["FeatureReward", "deep_samm_irl", "rollout_feature_expectations"]


class FeatureReward(Transform):
    """Replace the env reward by ``w . phi(td[feature_key])`` of the step's (shown)
    observation: r_t = w . phi(o_t), the linear reward of IRL on what the agent saw."""

    def __init__(self, features: Callable[[Tensor], Tensor], w: Tensor, *,
                 feature_key: str = "observation"):
        super().__init__(in_keys=[], out_keys=[])
        self.features = features
        self.register_buffer("w", torch.as_tensor(w, dtype=torch.float32).flatten())
        self.feature_key = feature_key

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase
              ) -> TensorDictBase:
        with torch.no_grad():
            phi = self.features(tensordict.get(self.feature_key)).to(torch.float32)
            r = phi @ self.w
        reward = next_tensordict.get("reward")
        next_tensordict.set("reward", r.reshape(reward.shape).to(reward.dtype))
        return next_tensordict


def rollout_feature_expectations(env: EnvBase, policy, features: Callable[[Tensor], Tensor],
                                 *, max_steps: int, gamma: float,
                                 feature_key: str | None = None) -> Tensor:
    """``[k]`` mu~ (Eq. 11) of ``policy`` from one episode per sub-env of the batched
    ``env`` (``policy=None``: uniformly random actions), phi read on ``feature_key``
    (default: the shown state or observation, :func:`neural_samm.data.rollout_keys`)."""
    demos = record_demonstrations(env, policy, max_steps=max_steps, gamma=gamma,
                                  observed_key=feature_key)
    return empirical_feature_expectations(demos, features)[1]


def deep_samm_irl(make_env: Callable[[int], EnvBase], features: Callable[[Tensor], Tensor],
                  expert_mu: Tensor, *, attack: Callable[[], Transform] | None = None,
                  feature_key: str = "observation", dqn: DQNConfig | None = None,
                  num_envs: int = 1, iterations: int = 8, episodes: int = 32,
                  max_steps: int = 500, gamma: float | None = None, clean: bool = False,
                  qp: str = "projection", select: str = "closest", tol: float = 1e-4,
                  seed: int = 0, progress: Callable[[IRLIteration], None] | None = None
                  ) -> IRLResult:
    """SAMM-IRL (Algorithm 3) with a DQN inner solver; see the module docs.

    Args:
        make_env: ``batch -> EnvBase`` without adversary: ``batch`` sub-envs (1: unbatched
            is fine) with an ``"observation"`` key.
        features: phi on ``td[feature_key]``, ``[..., k]``.
        expert_mu: ``[k]`` mu~_E from the expert's demonstrations (Eq. 11).
        attack: builds a fresh copy of the expert's fixed adversary transform (``None``: no
            adversary).
        feature_key: the tensordict entry phi reads (and rollouts record as observed).
        dqn: the inner DQN's hyper-parameters (``frames`` per IRL iteration); default
            :meth:`DQNConfig.cartpole` with 10k frames and the last network of each
            iteration (``select_every=0``: the learner of iteration i is its DQN's end
            point, as before the preset kept best snapshots).
        num_envs: sub-envs the DQN trains on.
        iterations, tol: at most ``iterations`` weight steps; stop when the margin
            (projection: ||mu~_E - mu_bar||) falls below tol.
        qp: the weight step, ``projection`` (Eq. 30-31) or ``max_margin`` (the QP).
        select: ``closest`` or ``last`` (deep policies cannot be mixed).
        episodes, max_steps: rollouts per mu~ estimate (one episode per sub-env).
        gamma: discount of the feature expectations (default ``dqn.gamma``).
        clean: train and measure the learner without the adversary (Max-Margin IRL).
        seed: seeds the DQN of iteration i with ``seed + i`` and the rollouts.
        progress: called with each iterate.

    Returns:
        :class:`~neural_samm.irl.IRLResult` (method ``deep_samm``, or ``deep_max_margin``
        with ``clean``): ``policy`` the selected greedy actor, ``model`` its Q-network, and
        each iterate's ``info["frames_per_second"]`` of its DQN.
    """
    if select not in ("closest", "last"):
        raise ValueError(f"select must be closest or last (DQN policies cannot be mixed); "
                         f"got {select!r}")
    cfg = dqn or DQNConfig.cartpole(frames=10_240, checkpoint_every=None, select_every=0)
    gamma = cfg.gamma if gamma is None else gamma
    mu_E = torch.as_tensor(expert_mu, dtype=torch.float64)
    if iterations < 1 or episodes < 1:
        raise ValueError(f"iterations and episodes must be >= 1; got {iterations}, {episodes}")
    use_attack = attack if not clean else None

    def env(batch: int, w: Tensor | None = None, seed_: int = 0) -> EnvBase:
        e = make_env(batch)
        e.set_seed(seed_)
        if use_attack is not None:
            e = append_attack(e, use_attack())
        if feature_key not in e.observation_spec.keys():
            raise ValueError(f"feature_key {feature_key!r} is not an observation of the env "
                             f"(keys: {sorted(map(str, e.observation_spec.keys()))}); "
                             "'shown_state' needs a grid attack, use 'state' without one")
        if w is not None:
            e = e.append_transform(FeatureReward(features, w, feature_key=feature_key))
        return e

    with isolated(seed):  # the random policy's actions; the caller's RNG is kept
        mu0 = rollout_feature_expectations(env(episodes, seed_=seed), None, features,
                                           max_steps=max_steps, gamma=gamma,
                                           feature_key=feature_key)

    def evaluate(w: Tensor, history) -> Iterate:
        """A DQN for r = w . phi (warm-started), and mu~ from rollouts of its greedy policy."""
        i = len(history)
        res = train_dqn(lambda: env(num_envs, w, seed + i), cfg.replace(seed=seed + i),
                        init_q_network=history[-1].model, progress=False)
        mu = rollout_feature_expectations(env(episodes, seed_=seed + 1000 + i), res.policy,
                                          features, max_steps=max_steps, gamma=gamma,
                                          feature_key=feature_key)
        return Iterate(res.policy, mu, model=res.q_network,
                       info={"frames_per_second": res.frames_per_second})

    return max_margin_loop(mu_E, evaluate, initial=Iterate(None, mu0), weight_step=qp,
                           select=select, iterations=iterations, tol=tol, eps=None,
                           progress=progress, method="deep_max_margin" if clean else "deep_samm",
                           options={"qp": qp, "feature_key": feature_key, "clean": clean})
