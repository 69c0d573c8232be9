"""Deep Q-learning in TorchRL with an observation adversary inside the training loop.

What it implements:

- DQN (Mnih et al., "Human-level control through deep reinforcement learning", Nature
  2015): an epsilon-greedy behaviour policy fills an experience-replay buffer; minibatches
  sampled uniformly from it train a Q-network towards ``r + gamma * max_a' Q_target(s', a')``
  with a delayed (target) copy of the network.
- Double DQN (van Hasselt, Guez & Silver, "Deep Reinforcement Learning with Double
  Q-learning", AAAI 2016): the bootstrap action is chosen by the online network and valued
  by the target network, ``r + gamma * Q_target(s', argmax_a' Q(s', a'))``
  (``DQNConfig.double_dqn``, on by default).

How it relates to the paper (``shared/paper/samm_irl.txt``): SAMM-IRL assumes an expert that
was trained *against* an adversary nu and acts on what it observes, a ~ pi(. | nu(s)),
while the world moves on the true state s. The paper's tabular experts are trained with
SARSA and its modification (Eq. 65-66, Appendix B.2.1; :func:`neural_samm.rl.sarsa`); this
package is the deep analogue for large or continuous observation spaces. The adversary is a
TorchRL :class:`~torchrl.envs.Transform` appended to the environment (built by
``adversary(q_network)``, e.g. an adversary's
:meth:`~neural_samm.adversaries.Adversary.attack_factory`), so the agent
stores, learns from and acts on the *perturbed* observation, exactly the agent of an
SA-MDP; the critic adversary of Appendix B.2 (item 3) reads the learner's live Q-network in
the single-process collector. When the transform keeps ``"clean_observation"``, the loop
logs the attack's effect on the agent (how much it moves Q and how often it flips the greedy
action).

Modules: ``config`` (:class:`DQNConfig` and its presets), ``networks``
(:func:`make_q_network`), ``learner`` (the TorchRL pieces built from one seed and one
training phase), ``td_loss`` (DQNLoss's loss on plain tensors), ``explore`` (the
collector's epsilon-greedy policy and the evaluations' greedy one, each in one module),
``records`` (counters, episode and attack histories, :class:`DQNResult`), ``checkpoint``
(the tensors-only checkpoint: save, load, resume checks), ``loop`` (:func:`train_dqn`),
``evaluate`` (:func:`evaluate_policy`).

TorchRL 0.15 pieces: :class:`~torchrl.collectors.Collector`,
:class:`~torchrl.data.TensorDictReplayBuffer` over a
:class:`~torchrl.data.LazyTensorStorage`, :class:`~torchrl.objectives.DQNLoss`
(``delay_value=True``), :class:`~torchrl.objectives.HardUpdate` (and
:class:`~torchrl.objectives.SoftUpdate`'s update rule, see
:class:`~neural_samm.rl.deep.learner.FusedSoftUpdate`), :class:`~torchrl.modules.QValueActor` and
:class:`~torchrl.modules.EGreedyModule`, TensorBoard via
:class:`~torchrl.record.loggers.tensorboard.TensorboardLogger`.

Checkpoints and exact resumption: every ``checkpoint_every`` frames the loop (1) writes,
when ``checkpoint_dir`` is given, an atomic checkpoint of tensors and plain numbers only
(``checkpoint``), and (2) reseeds the environment with ``seed + frames`` and resets it.
Step (2) runs whether or not checkpoints are written, so an uninterrupted run and a run
resumed from any checkpoint take the same path by construction and end with
bitwise-identical weights on the same machine (CPU). The cost is one truncated episode per
checkpoint interval (its transitions stay valid: a cut episode is not marked done, so its
last transition bootstraps).

Speed (``benchmarks/dqn.py``): the gradient phase samples all its minibatches in one call,
reads them as plain tensors and computes DQNLoss's loss without its functional parameter
swaps (``td_loss``), uses fused Adam and a fused soft target update; the collector runs the
epsilon-greedy policy as one module (``explore``), skips trajectory ids, and the buffer
stores only the keys DQNLoss reads. Training is bitwise what the TorchRL pieces compute
(``tests/test_td_loss.py``). TorchRL costs ~0.35 ms per environment step at
batch size 1, so batch the environment (a batched ``GridEnv``, or a gymnasium
``SyncVectorEnv`` behind ``GymWrapper`` with ``autoreset_mode=SAME_STEP``) when collection
dominates.

Importing this package does not import TorchRL; the names load on first use.

Examples:
    >>> from torchrl.envs import GymEnv
    >>> res = train_dqn(lambda: GymEnv("CartPole-v1"), DQNConfig.cartpole())  # doctest: +SKIP
    >>> ev = evaluate_policy(GymEnv("CartPole-v1"), res.policy, episodes=10)  # doctest: +SKIP
    >>> ev.mean_return  # doctest: +SKIP
"""

from ..._lazy import lazy_exports
from .config import LOSS_FUNCTIONS, TARGET_UPDATES, DQNConfig, config_dict
from .networks import OBS_KINDS, make_q_network, q_network_size

__all__ = [
    "CHECKPOINT_NAME",
    "LOSS_FUNCTIONS",
    "OBS_KINDS",
    "TARGET_UPDATES",
    "DQNConfig",
    "DQNResult",
    "EvalResult",
    "config_dict",
    "evaluate_policy",
    "load_checkpoint",
    "make_q_network",
    "q_network_size",
    "train_dqn",
]

# the names whose modules import TorchRL
_LAZY = {"CHECKPOINT_NAME": ".checkpoint", "load_checkpoint": ".checkpoint",
         "DQNResult": ".records", "train_dqn": ".loop", "EvalResult": ".evaluate",
         "evaluate_policy": ".evaluate"}

__getattr__ = lazy_exports(__name__, _LAZY, globals())
