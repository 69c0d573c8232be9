"""A learned adversary: the optimal adversary of a fixed policy, learned by RL in the
adversary's MDP (Zhang et al. 2021, "Robust RL on State Observations with Learned Optimal
Adversary", ATLA: Section 3, the adversary's MDP of a fixed victim; the discrete case here).

Against a fixed observation policy pi(a | s_hat) of an SA-MDP, the adversary is itself an
agent in an ordinary MDP (the SA-MDP paper's Lemma 1 / Zhang et al. 2020 Lemma 1): its state
is the true state s, its action a choice j of a shown state ``B(s)[j]``, the victim then acts
``a ~ pi(. | B(s)[j])``, the world moves ``s' ~ P(. | s, a)`` and the adversary is paid
``-R(s)`` (the victim's reward on the true state, negated), with the victim's discount.
Its optimal policy is the optimal adversary nu*(pi) of Eq. 6, which
:func:`~neural_samm.adversaries.optimal.solve_optimal_adversary` computes exactly when the
tables are known; here it is learned from episodes alone, by DQN over the ``J`` choices
(:func:`~neural_samm.rl.deep.train_dqn`), which is what scales to victims whose tables are
not available. On tabular problems the two are compared (``tests/test_learned_adversary.py``):
that comparison is the check that the learner finds the optimum.

:class:`AdversaryMDPEnv` is the adversary's MDP as a batched TorchRL environment, in pure
torch, read from the SA-MDP's tables (so it cannot drift from the exact solver's model);
:func:`learn_adversary` trains the DQN and returns its greedy kernel and the victim's value
under it (exact policy evaluation, Eq. 4).

Why hand-written and not a wrapper around :class:`~neural_samm.samdp.GridEnv`: the
adversary's action, the victim's sampled action and the negated reward all sit inside one
step; a TorchRL transform cannot change the action space of the env below it.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from torch import Tensor, nn
from torchrl.data import Bounded, Categorical, Composite, OneHot, Unbounded
from torchrl.envs import EnvBase

from ...samdp import PerturbationKernel, TabularSAMDP
from ...samdp.operators import policy_evaluation
from ...samdp.torch_env import transition_cdf

__all__ = ["AdversaryMDPEnv", "LearnedAdversaryResult", "learn_adversary"]


class AdversaryMDPEnv(EnvBase):
    """The adversary's MDP of a fixed victim policy on a :class:`TabularSAMDP` (module docs).

    Args:
        samdp: the SA-MDP (its ``perturb_set`` / ``perturb_mask`` are the choices).
        policy: ``[S, A]`` the victim's observation policy pi(a | s_hat).
        reward: ``[S]`` the victim's reward on the true state; the adversary is paid its
            negation.
        observations: ``[S, D]`` what the adversary observes of the true state (default:
            one-hot state vectors).
        batch_size: parallel copies.
        max_steps: steps before truncation (the return is discounted by the SA-MDP's gamma,
            so ``gamma ** max_steps`` bounds what truncation leaves out).
        seed: seed of the env's generator (the initial states, the victim's actions and the
            transitions).

    Keys: ``"observation"`` ``[*B, D]``, ``"state"`` ``[*B]``, ``"step_count"``,
    ``"action"`` one-hot ``[*B, J]`` (choice ``j`` shows ``B(s)[j]``; a padded ``j`` beyond
    ``|B(s)|`` shows ``B(s)[0]``), ``("next", "reward")`` = ``-R(s)``. A terminal state pays
    and ends the episode, as in :class:`~neural_samm.samdp.GridEnv`.
    """

    batch_locked = True

    def __init__(self, samdp: TabularSAMDP, policy: Tensor, reward: Tensor, *,
                 observations: Tensor | None = None, batch_size=(16,), max_steps: int = 100,
                 seed: int | None = None) -> None:
        super().__init__(device="cpu", batch_size=torch.Size(batch_size))
        S, A, M = samdp.next_state.shape
        J = samdp.perturb_set.shape[1]
        policy = torch.as_tensor(policy, dtype=torch.float64)
        reward = torch.as_tensor(reward, dtype=torch.float64)
        if policy.shape != (S, A) or reward.shape != (S,):
            raise ValueError(f"policy must be [S, A] = [{S}, {A}] and reward [S] = [{S}]; got "
                             f"{tuple(policy.shape)} and {tuple(reward.shape)}")
        if observations is None:
            observations = torch.eye(S)
        observations = torch.as_tensor(observations, dtype=torch.float32)
        if observations.dim() != 2 or observations.shape[0] != S:
            raise ValueError(f"observations must be [S, D] with S = {S}; got "
                             f"{tuple(observations.shape)}")
        if not isinstance(max_steps, int) or isinstance(max_steps, bool) or max_steps < 1:
            raise ValueError(f"max_steps must be an int >= 1; got {max_steps!r}")
        self.samdp, self.max_steps = samdp, max_steps
        self._S, self._A, self._M, self._J = S, A, M, J
        # a padded choice shows the first entry of B(s)
        self._shown = torch.where(samdp.perturb_mask, samdp.perturb_set,
                                  samdp.perturb_set[:, :1]).cpu()  # [S, J]
        # inverse-CDF tables whose entries from the last positive one on are 2, so rounding
        # never draws a zero-probability action, outcome or start (as GridEnv's)
        self._pi_cdf = transition_cdf(policy).to(torch.float32)  # [S, A]
        self._p_cdf = transition_cdf(samdp.prob.cpu()).to(torch.float32).reshape(S * A, M)
        self._next = samdp.next_state.cpu().reshape(S * A, M)
        self._reward = (-reward).to(torch.float32).cpu()
        self._terminal = samdp.terminal.cpu()
        self._init_cdf = transition_cdf(samdp.initial.cpu()).to(torch.float32)
        self._obs = observations.cpu()
        B = self.batch_size
        self.observation_spec = Composite(
            observation=Unbounded(shape=(*B, observations.shape[1]), dtype=torch.float32),
            state=Bounded(0, S - 1, shape=B, dtype=torch.int64),
            step_count=Unbounded(shape=(*B, 1), dtype=torch.int64), shape=B)
        self.action_spec = OneHot(J, shape=(*B, J))
        self.reward_spec = Unbounded(shape=(*B, 1), dtype=torch.float32)
        flag = Categorical(2, shape=(*B, 1), dtype=torch.bool)
        self.done_spec = Composite(done=flag.clone(), terminated=flag.clone(),
                                   truncated=flag.clone(), shape=B)
        self._rng = torch.Generator()
        self._set_seed(seed)

    def _set_seed(self, seed: int | None) -> None:
        if seed is None:
            self._rng.seed()
        else:
            self._rng.manual_seed(int(seed))

    def _draw(self, cdf: Tensor) -> Tensor:
        """One index per row of ``cdf [N, K]`` (inverse CDF, one uniform each; the 2s of
        :func:`~neural_samm.samdp.torch_env.transition_cdf` keep it below K)."""
        u = torch.rand((cdf.shape[0], 1), generator=self._rng)
        return (cdf <= u).sum(-1)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        B = self.batch_size
        n = B.numel()
        state = self._draw(self._init_cdf.expand(n, -1)).view(B)
        count = torch.zeros((*B, 1), dtype=torch.int64)
        if tensordict is not None and "_reset" in tensordict.keys() and "state" in \
                tensordict.keys():
            mask = tensordict.get("_reset").reshape(B)
            state = torch.where(mask, state, tensordict.get("state"))
            if "step_count" in tensordict.keys():
                count = torch.where(mask.view(*B, 1), count, tensordict.get("step_count"))
        flags = torch.zeros((*B, 1), dtype=torch.bool)
        return TensorDict({"observation": self._obs[state], "state": state,
                           "step_count": count, "done": flags, "terminated": flags.clone(),
                           "truncated": flags.clone()}, batch_size=B)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        B = self.batch_size
        s = tensordict.get("state").reshape(-1)
        j = tensordict.get("action").reshape(-1, self._J).to(torch.uint8).argmax(-1)
        shown = self._shown[s, j]
        a = self._draw(self._pi_cdf[shown])  # the victim acts on what it is shown
        row = s * self._A + a
        nxt = self._next[row, self._draw(self._p_cdf[row])]
        count = tensordict.get("step_count") + 1
        terminated = self._terminal[s].view(*B, 1)
        truncated = count >= self.max_steps
        nxt = nxt.view(B)
        return TensorDict({"observation": self._obs[nxt], "state": nxt, "step_count": count,
                           "reward": self._reward[s].view(*B, 1),
                           "done": terminated | truncated, "terminated": terminated,
                           "truncated": truncated}, batch_size=B)


@dataclass(frozen=True)
class LearnedAdversaryResult:
    """What :func:`learn_adversary` returns.

    Attributes:
        kernel: the learned deterministic adversary, ``nu(s) = B(s)[argmax_j Q(o(s), j)]``.
        shown: ``[S]`` the state it shows at each true state.
        value: the victim's value E_{P0} V_{pi o nu} under it (exact, Eq. 4).
        q_network: the adversary's Q-network ``[S, D] -> [S, J]``.
        result: the :class:`~neural_samm.rl.deep.DQNResult` of its training.
    """

    kernel: PerturbationKernel
    shown: Tensor
    value: float
    q_network: nn.Module
    result: object


def learn_adversary(samdp: TabularSAMDP, policy: Tensor, reward: Tensor, *, config=None,
                    observations: Tensor | None = None, num_envs: int = 16,
                    max_steps: int = 100, progress: bool = False) -> LearnedAdversaryResult:
    """Learn the optimal adversary of the fixed ``policy`` by DQN in its MDP (module docs).

    Args:
        samdp, policy, reward: the SA-MDP, the victim's ``[S, A]`` observation policy and its
            ``[S]`` reward on the true state.
        config: the adversary's :class:`~neural_samm.rl.deep.DQNConfig` (default: the grid
            preset); its ``gamma`` is replaced by the SA-MDP's, which the adversary's return
            must share.
        observations: ``[S, D]`` what the adversary observes (default one-hot states).
        num_envs, max_steps: parallel episodes and the episode cap of its MDP.
        progress: show the DQN's progress bar.
    """
    from .config import DQNConfig
    from .loop import train_dqn

    cfg = (config or DQNConfig.grid()).replace(gamma=float(samdp.gamma))
    seed = cfg.seed

    def env_fn():
        return AdversaryMDPEnv(samdp, policy, reward, observations=observations,
                               batch_size=(num_envs,), max_steps=max_steps, seed=seed)

    res = train_dqn(env_fn, cfg, progress=progress, obs_kind="vector")
    obs = env_fn()._obs
    with torch.no_grad():
        q = res.q_network(obs).double()  # [S, J]
    q = q.masked_fill(~samdp.perturb_mask.cpu(), -torch.inf)
    j = q.argmax(1)
    weight = torch.zeros(samdp.perturb_set.shape, dtype=torch.float64)
    weight[torch.arange(samdp.num_states), j] = 1.0
    kernel = PerturbationKernel(samdp.perturb_set.cpu(), weight)
    shown = samdp.perturb_set.cpu()[torch.arange(samdp.num_states), j]
    value = policy_evaluation(samdp, torch.as_tensor(policy, dtype=torch.float64),
                              torch.as_tensor(reward, dtype=torch.float64), kernel).value
    return LearnedAdversaryResult(kernel=kernel, shown=shown, value=value,
                                  q_network=res.q_network, result=res)
