"""Keeping the best Q-network a run passed through, judged by greedy evaluation episodes.

Why: DQN's return on CartPole with rl-baselines3-zoo's tuned hyper-parameters is not
monotone in training time. Every run reaches 500 at some point and many lose it again
before the 50k-frame budget ends (the replay buffer fills with near-upright states and the
Q-values of the rest drift); stable-baselines3's DQN does the same with the same
hyper-parameters (``benchmarks/dqn_returns.py`` measures both side by side). What
rl-baselines3-zoo publishes is the best model of its ``EvalCallback``; this is that rule,
made exact and resumable:

- every ``DQNConfig.select_every`` frames and at the end, the greedy policy plays
  ``select_episodes`` whole episodes in a fresh copy of the training conditions
  (``env_fn()`` with the adversary's transform over the live Q-network, when there is one),
  always from the same seed (``config.seed + EVAL_SEED_OFFSET``): every snapshot faces the
  same start states and adversary draws;
- with ``DQNConfig.robust_select_under_attack`` (SA-DQN) the snapshot plays the same
  episodes a second time under :func:`pgd_judge`'s attack (10 steps of PGD towards the worst
  action, SA-DQN's attack, at the regulariser's radius, on the live Q-network) and its score
  is the lower of the two means: a snapshot is kept for holding its return under attack
  without giving up its clean return (a score of the attacked return alone would keep a
  network that co-adapts with the attack, as ``benchmarks/robustness.py``'s
  ``under_attack`` mode does). The paper reports its final networks; this is rl-zoo's
  best-snapshot rule applied to the robustness SA-DQN trains for;
- with ``DQNConfig.select_clean_too`` (training under an adversary) the snapshot also plays
  the same episodes clean, in ``env_fn()`` without the adversary, and its score is the lower
  of the two means: a network that co-adapts with the attack it trains against (high
  return under it, low clean) is not kept. Off by default: on CartPole it raised the clean
  return and lowered the return under the attack (``docs/results.md``);
- the snapshot with the highest mean return (score) is kept (ties: the later one, which has had
  more training) and is what the run returns;
- the evaluation runs inside :func:`neural_samm.rng.isolated` (a fork of torch's RNG), in
  an env of its own, so the training run draws the same numbers with and without it, and
  the checkpoint holds the evaluations and the kept weights, so a resumed run returns the
  same network.

The episodes judged here are not the ones a report uses: ``neural-samm evaluate`` and the
benchmarks play other seeds.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable
from dataclasses import dataclass, field

from torch import nn
from torchrl.envs import EnvBase, Transform

from ...adversaries.transform import append_attack
from ...rng import isolated
from .evaluate import evaluate_policy

__all__ = ["EVAL_SEED_OFFSET", "SELECT_PGD_STEPS", "Selection", "pgd_judge"]

#: evaluation episodes are seeded ``config.seed + EVAL_SEED_OFFSET`` (the training env is
#: seeded ``config.seed + frames``: the two meet only in a run of 10^7 frames)
EVAL_SEED_OFFSET = 10_000_000
#: PGD steps of :func:`pgd_judge`'s attack (SA-DQN's attack and ``neural-samm evaluate``'s)
SELECT_PGD_STEPS = 10


def pgd_judge(eps: float, steps: int = SELECT_PGD_STEPS) -> Callable[[nn.Module], Transform]:
    """``q_network -> Transform``: PGD in the L-inf ball of radius ``eps`` (raw observation
    units) minimising the cross-entropy towards the worst clean action on ``q_network``
    (``target_cross_entropy``, SA-DQN's attack), the attack a snapshot faces with
    ``DQNConfig.robust_select_under_attack``. Deterministic (no random start)."""
    from ...adversaries.ball_attacks import PGDAttack
    from ...adversaries.transform import ObservationAttack

    return lambda q_network: ObservationAttack(PGDAttack(q_network, eps, steps=steps,
                                                         targeted=True))


@dataclass
class Selection:
    """The evaluations of a run so far and the best snapshot.

    Attributes:
        frames: frame counter at each evaluation.
        returns: mean greedy return of each evaluation (with an ``attack``: the score, the
            lower of the clean and the attacked mean).
        best_return: the highest of ``returns`` (``-inf`` before the first).
        best_frames: the frame counter of the kept snapshot (-1 before the first).
        best_state: the kept Q-network's ``state_dict`` (``None`` before the first).
    """

    frames: list[int] = field(default_factory=list)
    returns: list[float] = field(default_factory=list)
    best_return: float = -math.inf
    best_frames: int = -1
    best_state: dict | None = None

    def evaluate(self, q_network: nn.Module, actor, env_fn: Callable[[], EnvBase],
                 adversary: Callable[[nn.Module], Transform] | None, *, episodes: int,
                 seed: int, frames: int,
                 attack: Callable[[nn.Module], Transform] | None = None,
                 clean_too: bool = False) -> float:
        """Play ``episodes`` greedy episodes with ``actor`` (over ``q_network``) in
        ``env_fn()`` under ``adversary``, the same episodes (same seed) in ``env_fn()``
        clean when ``clean_too`` (and there is an ``adversary``), and under ``attack``
        instead when it is given; record the lowest of these mean returns at ``frames`` and
        keep a copy of ``q_network`` when it is the best so far; returns what it
        recorded."""
        mean = self._play(q_network, actor, env_fn, adversary, episodes, seed)
        if clean_too and adversary is not None:
            mean = min(mean, self._play(q_network, actor, env_fn, None, episodes, seed))
        if attack is not None:
            mean = min(mean, self._play(q_network, actor, env_fn, attack, episodes, seed))
        self.frames.append(int(frames))
        self.returns.append(mean)
        if mean >= self.best_return:
            self.best_return, self.best_frames = mean, int(frames)
            self.best_state = copy.deepcopy(q_network.state_dict())
        return mean

    @staticmethod
    def _play(q_network, actor, env_fn, adversary, episodes: int, seed: int) -> float:
        with isolated(seed):
            env = env_fn()
            if adversary is not None:
                env = append_attack(env, adversary(q_network))
            try:
                return float(evaluate_policy(env, actor, episodes=episodes,
                                             seed=seed).mean_return)
            finally:
                env.close()

    def state_dict(self) -> dict:
        """What a checkpoint holds of it (tensors and plain numbers)."""
        return {"frames": list(self.frames), "returns": list(self.returns),
                "best_return": self.best_return, "best_frames": self.best_frames,
                "best_state": self.best_state}

    @classmethod
    def from_state_dict(cls, state: dict | None) -> Selection:
        if not state:
            return cls()
        return cls(frames=[int(f) for f in state["frames"]],
                   returns=[float(r) for r in state["returns"]],
                   best_return=float(state["best_return"]),
                   best_frames=int(state["best_frames"]), best_state=state["best_state"])
