"""ATLA's alternation on grids: a DQN expert trained against an adversary that is re-learned,
by RL in the adversary's MDP, against the expert as it improves (Zhang et al. 2021, "Robust
RL on State Observations with Learned Optimal Adversary", Algorithm 1: the agent's and the
adversary's training alternate; the adversary's MDP of a fixed agent is Section 3).

How the alternation is laid over the DQN loop (:func:`~neural_samm.rl.deep.train_dqn`):
the run is one ordinary run (one replay buffer, one optimiser, one epsilon schedule) whose
environment carries a :class:`~neural_samm.adversaries.env_attacks.KernelAttack`; at each of
its segments (the stretches between checkpoint boundaries, ``checkpoint_every`` frames) the
loop calls :meth:`Alternation.on_segment`, which

1. reads the live network's greedy observation policy on every state,
2. learns that policy's optimal adversary by DQN over the B(s) choices
   (:func:`~neural_samm.rl.deep.adversary.learn_adversary`: the adversary's turn of ATLA),
3. swaps the kernel the environment's attack samples (the agent's turn follows: the next
   segment's frames).

The first segment is clean (the identity kernel): the first adversary is learned against a
policy that has learned something. The alternation is at the checkpoint boundaries so a
resumed run equals an uninterrupted one: the adversary of a boundary is a function of the
network saved there (its DQN draws from its own seeded RNG,
:func:`neural_samm.rng.isolated`), so a resume re-learns the same one.

Each round also records what tables give exactly on a grid: the policy's value clean, under
the learned adversary and under the exact optimal adversary
(:func:`~neural_samm.adversaries.solve_optimal_adversary`, Eq. 6); the learned value is never
below the exact one, and their gap is how far the learned adversary is from optimal.

Why a class of its own and not an adversary kind's environment face: the face builds an
attack once, for a learner whose policy it then reads step by step; this one must be
re-learned between the learner's updates, which only the loop's boundaries can schedule.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import torch
from torch import Tensor, nn

from ...adversaries.env_attacks import KernelAttack
from ...adversaries.optimal import solve_optimal_adversary
from ...adversaries.transform import ObservationAttack
from ...devices import module_device
from ...samdp import GridWorld, PerturbationKernel
from ...samdp.operators import policy_evaluation
from .adversary import LearnedAdversaryResult, learn_adversary

__all__ = ["Alternation", "Round", "greedy_policy", "q_table"]


def q_table(grid: GridWorld, q_network: nn.Module, obs_mode: str) -> Tensor:
    """``[S, A]`` float64 Q(obs(s), .) of every state of ``grid``."""
    obs = grid.observe(torch.arange(grid.build().num_states), obs_mode)
    with torch.no_grad():
        return q_network(obs.to(module_device(q_network))).double().cpu()


def greedy_policy(q: Tensor) -> Tensor:
    """``[S, A]`` the deterministic policy of ``argmax_a q[s, a]`` (the first of tied
    actions, as ``torch.argmax`` and :class:`~torchrl.modules.QValueActor` choose)."""
    return torch.nn.functional.one_hot(q.argmax(1), q.shape[1]).double()


@dataclass(frozen=True)
class Round:
    """One adversary turn: at ``frames``, against the network's greedy policy then.

    Attributes:
        frames: the learner's frames when the adversary was learned.
        policy: ``[S, A]`` the greedy observation policy it was learned against.
        shown: ``[S]`` the state the learned adversary shows at each true state.
        clean_value: E_{P0} V_pi without an attack (Eq. 4, exact).
        learned_value: E_{P0} V_{pi o nu} under the learned adversary nu (exact).
        optimal_value: E_{P0} V_{pi o nu*} under the exact optimal adversary (Eq. 6).
    """

    frames: int
    policy: Tensor
    shown: Tensor
    clean_value: float
    learned_value: float
    optimal_value: float

    def as_dict(self) -> dict:
        return {"frames": self.frames, "clean_value": self.clean_value,
                "learned_value": self.learned_value, "optimal_value": self.optimal_value}


class Alternation:
    """The adversary side of ATLA's alternation for :func:`~neural_samm.rl.deep.train_dqn`
    on a grid (module docs): pass :meth:`factory` as its ``adversary`` and
    :meth:`on_segment` as its ``on_segment``.

    Args:
        grid: the grid world (its SA-MDP gives B(s), the dynamics and P0).
        obs_mode: the environment's observation mode (what the learner's network reads).
        reward: ``[S]`` the learner's reward on the true state (the adversary is paid its
            negation).
        config: the adversary's :class:`~neural_samm.rl.deep.DQNConfig` (e.g.
            :meth:`~neural_samm.rl.learned_adversary.LearnedAdversary.grid_config`).
        name: the attack's name in metrics.
        seed: seed of the attacks' own generators (a deterministic kernel draws nothing).
        progress: print one line per round (through ``tqdm.write``, beside the loop's bar).

    Attributes:
        rounds: the :class:`Round` of every adversary turn so far (in a resumed run, those
            since the resume).
        kernel: the kernel the environment's attack samples now.
    """

    def __init__(self, grid: GridWorld, obs_mode: str, reward: Tensor, *, config,
                 name: str = "learned", seed: int | None = 0, progress: bool = False):
        self.grid = grid
        self.samdp = grid.build()
        self.obs_mode = obs_mode
        self.reward = torch.as_tensor(reward, dtype=torch.float64).cpu()
        if self.reward.shape != (self.samdp.num_states,):
            raise ValueError(f"reward must be [S] = [{self.samdp.num_states}], got "
                             f"{tuple(self.reward.shape)}")
        self.config = config
        self.name = name
        self.seed = seed
        self.progress = progress
        self.kernel = PerturbationKernel.identity(self.samdp.num_states)
        self.rounds: list[Round] = []
        self._attacks: list[KernelAttack] = []

    def factory(self, q_network: nn.Module) -> ObservationAttack:
        """The loop's ``adversary``: a transform sampling the current kernel (every attack
        built here follows the later swaps: the training env's and the selection's)."""
        attack = KernelAttack(self.kernel, self.grid, self.obs_mode, seed=self.seed,
                              name=self.name)
        self._attacks.append(attack)
        return ObservationAttack(attack)

    def learn(self, q_network: nn.Module, frames: int) -> LearnedAdversaryResult:
        """Learn the optimal adversary of the network's greedy policy and record the
        :class:`Round` (without swapping the kernel)."""
        t0 = time.perf_counter()
        policy = greedy_policy(q_table(self.grid, q_network, self.obs_mode))
        res = learn_adversary(self.samdp, policy, self.reward, config=self.config)
        clean = policy_evaluation(self.samdp, policy, self.reward).value  # no adversary
        optimal = solve_optimal_adversary(self.samdp, policy, self.reward).value
        self.rounds.append(Round(frames=frames, policy=policy, shown=res.shown,
                                 clean_value=float(clean), learned_value=float(res.value),
                                 optimal_value=float(optimal)))
        if self.progress:
            from tqdm.auto import tqdm

            rd = self.rounds[-1]
            tqdm.write(f"alternation at {frames} frames: the greedy policy's value "
                       f"{rd.clean_value:.3f} clean, {rd.learned_value:.3f} under the learned "
                       f"adversary, {rd.optimal_value:.3f} under the exact optimal one "
                       f"(learned in {time.perf_counter() - t0:.1f} s)")
        return res

    def on_segment(self, q_network: nn.Module, frames: int) -> None:
        """The loop's ``on_segment``: clean at frame 0; after, the adversary learned against
        the live network replaces the kernel."""
        if frames == 0:
            return
        self.kernel = self.learn(q_network, frames).kernel
        for attack in self._attacks:
            attack.replace_kernel(self.kernel)
