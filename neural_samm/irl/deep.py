"""SAMM-IRL beyond tabular worlds: Algorithm 3 with a deep (DQN) inner solver.

The loop is the paper's Algorithm 3 with Abbeel & Ng's projection step (Eq. 30-31), over
any TorchRL environment:

1. mu~^(0): believed feature expectations (Eq. 11) of a uniformly random policy, estimated
   from ``episodes`` rollouts under the fixed adversary;
2. for i = 1..iterations: w^(i) = (mu~_E - mu_bar^(i-1)) / ||.|| (projection step);
   train a DQN (:func:`neural_samm.rl.dqn.train_dqn`, warm-started from the previous
   iteration's Q-network) on the reward r_t = w^(i) . phi(o_t) of the *shown* observation
   (:class:`FeatureReward`; the believed reward of SAMM-IRL) with the fixed adversary in
   the environment (the expert's adversary, Figure 3b); estimate mu~^(i) from rollouts of
   its greedy policy under the same adversary; mu_bar^(i) by Eq. 30-31;
3. return the w (and policy) whose mu~ came closest to mu~_E (the ``closest`` rule of
   :func:`~neural_samm.irl.samm_irl`).

With ``clean=True`` the learner trains and is measured without the adversary: the
Max-Margin IRL baseline (Algorithm 1) on the same expert data. Evaluate the result by the
true return of its policy under attack (:func:`neural_samm.rl.dqn.evaluate_policy`),
against the expert's and the baseline's.

Features are a callable on the tensordict entry ``feature_key`` (``"observation"`` for
vector observations such as CartPole's with :class:`~neural_samm.features.BoxRBFFeatures`;
on grids ``"shown_state"`` with a feature-table lookup), and the same entry is what
:func:`neural_samm.data.record_demonstrations` stores as ``observed``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from torch import Tensor, nn
from torchrl.envs import EnvBase, Transform

from ..data import empirical_feature_expectations, record_demonstrations
from ..rl.deep import DQNConfig, train_dqn
from .max_margin import projection_step

__all__ = ["DeepIRLIteration", "DeepIRLResult", "FeatureReward", "deep_samm_irl",
           "rollout_feature_expectations"]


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


@dataclass(frozen=True)
class DeepIRLIteration:
    """One pass: ``w`` (None for i = 0), ``believed_mu [k]``, ``distance`` to mu~_E,
    the projection ``margin`` ||mu~_E - mu_bar||, and the DQN's ``frames_per_second``."""

    index: int
    w: Tensor | None
    believed_mu: Tensor
    distance: float
    margin: float
    frames_per_second: float


@dataclass(frozen=True)
class DeepIRLResult:
    """The selected ``w`` and its greedy ``policy`` / ``q_network``, and the history."""

    w: Tensor
    policy: nn.Module
    q_network: nn.Module
    history: tuple[DeepIRLIteration, ...]
    selected: int

    @property
    def final_distance(self) -> float:
        return self.history[self.selected].distance


def deep_samm_irl(make_env: Callable[[int], EnvBase], features: Callable[[Tensor], Tensor],
                  expert_mu: Tensor, *, attack: Callable[[], Transform] | None = None,
                  feature_key: str = "observation", dqn: DQNConfig | None = None,
                  num_envs: int = 1, iterations: int = 8, episodes: int = 32,
                  max_steps: int = 500, gamma: float | None = None, clean: bool = False,
                  tol: float = 1e-4, seed: int = 0,
                  progress: Callable[[DeepIRLIteration], None] | None = None) -> DeepIRLResult:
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
            :meth:`DQNConfig.cartpole` with 10k frames.
        num_envs: sub-envs the DQN trains on.
        iterations, tol: at most ``iterations`` QP steps; stop when ||mu~_E - mu_bar|| < tol.
        episodes, max_steps: rollouts per mu~ estimate (one episode per sub-env).
        gamma: discount of the feature expectations (default ``dqn.gamma``).
        clean: train and measure the learner without the adversary (Max-Margin IRL).
        seed: seeds the DQN of iteration i with ``seed + i`` and the rollouts.
        progress: called with each iterate.
    """
    cfg = dqn or DQNConfig.cartpole(frames=10_240, checkpoint_every=None)
    gamma = cfg.gamma if gamma is None else gamma
    mu_E = torch.as_tensor(expert_mu, dtype=torch.float64)
    if iterations < 1 or episodes < 1:
        raise ValueError(f"iterations and episodes must be >= 1; got {iterations}, {episodes}")
    use_attack = attack if not clean else None

    def env(batch: int, w: Tensor | None = None, seed_: int = 0) -> EnvBase:
        e = make_env(batch)
        e.set_seed(seed_)
        if use_attack is not None:
            e = e.append_transform(use_attack())
        if feature_key not in e.observation_spec.keys():
            raise ValueError(f"feature_key {feature_key!r} is not an observation of the env "
                             f"(keys: {sorted(map(str, e.observation_spec.keys()))}); "
                             "'shown_state' needs a grid attack, use 'state' without one")
        if w is not None:
            e = e.append_transform(FeatureReward(features, w, feature_key=feature_key))
        return e

    torch.manual_seed(seed)
    mu0 = rollout_feature_expectations(env(episodes, seed_=seed), None, features,
                                       max_steps=max_steps, gamma=gamma,
                                       feature_key=feature_key)
    history = [DeepIRLIteration(0, None, mu0, float((mu_E - mu0).norm()), float("nan"), 0.0)]
    if progress:
        progress(history[0])
    mu_bar, q_prev, best = mu0, None, None
    for i in range(1, iterations + 1):
        if i > 1:
            _, mu_bar, _ = projection_step(mu_E, mu_bar, history[-1].believed_mu)
        w = mu_E - mu_bar
        margin = float(w.norm())
        if margin < tol:
            break
        w = w / margin
        res = train_dqn(lambda w=w, i=i: env(num_envs, w, seed + i),
                        cfg.replace(seed=seed + i), init_q_network=q_prev, progress=False)
        q_prev = res.q_network
        mu = rollout_feature_expectations(env(episodes, seed_=seed + 1000 + i), res.policy,
                                          features, max_steps=max_steps, gamma=gamma,
                                          feature_key=feature_key)
        it = DeepIRLIteration(i, w, mu, float((mu_E - mu).norm()), margin,
                              res.frames_per_second)
        history.append(it)
        if progress:
            progress(it)
        if best is None or it.distance < best[0].distance:
            best = (it, res)
    if best is None:
        raise RuntimeError("deep_samm_irl stopped before its first iteration: the random "
                           "policy already matches mu~_E within tol")
    it, res = best
    return DeepIRLResult(w=it.w, policy=res.policy, q_network=res.q_network,
                         history=tuple(history), selected=it.index)
