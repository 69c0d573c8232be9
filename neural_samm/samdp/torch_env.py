"""A batched TorchRL environment for any :class:`~neural_samm.samdp.GridWorld`, in pure torch.

:class:`GridEnv` steps thousands of copies of a grid at once. Its dynamics are read from the
grid's :class:`~neural_samm.samdp.TabularSAMDP` (``grid.build()``): ``next_state[s, a, m]``
and ``prob[s, a, m]``, so the environment cannot drift from the tabular model the exact
solvers use.

Semantics (the same as :func:`neural_samm.data.sample_demonstrations` and the tabular
operators):

- ``s_0 ~ P0`` (``samdp.initial``); at step t the agent in true state ``s_t`` takes ``a_t``,
  collects ``r_t = R(s_t)`` and moves to ``s_{t+1} ~ P(. | s_t, a_t)``.
- A terminal state (the goal when ``grid.terminal_goal``) ends the episode *after its reward
  is received*: the step taken on the goal pays ``R(goal)`` and returns ``terminated=True``.
  The agent therefore sees the goal once (an adversary may perturb that observation), just
  as a tabular episode records ``(goal, R(goal))`` as its last step. Without
  ``terminal_goal`` the goal is absorbing and keeps paying its reward.
- ``reward_timing="arrival"`` (as the gymnasium env's default, FrozenLake and MiniGrid):
  the step pays ``R(s_{t+1})``, the reward of the cell arrived at, and arriving at a terminal
  state ends the episode there (an episode started on one pays its reward on the first step
  and ends); the expected discounted return from ``s_0`` is ``(V(s_0) - R(s_0)) / gamma``
  with V the tabular values (``docs/environments.md``). The default here stays
  ``"departure"``, the semantics above: the DQN loop, its presets and the shipped models
  were trained and scored with it.
- ``truncated`` is set on the step after which ``step_count`` reaches ``max_steps``
  (``None``: never), so an episode has at most ``max_steps`` steps.

Tensordict keys (``B`` = ``batch_size``):

- ``"observation"``: ``grid.observe(state, obs_mode)``: index ``[*B]`` int64, coords
  ``[*B, 2]`` float32 ``(row, col)``, one_hot ``[*B, S]`` float32, image
  ``[*B, 3, rows, cols]`` float32 (channels: agent, goal, danger).
- ``"state"``: ``[*B]`` int64, the true state index. It is part of the observation spec so
  observation adversaries can read it to perturb within B(s). The env steps *from*
  ``tensordict["state"]`` (it keeps no hidden state), so write the shown state to
  ``"observation"``, never to ``"state"``.
- ``"step_count"``: ``[*B, 1]`` int64, steps taken in the current episode.
- ``"action"``: one-hot ``[*B, 4]`` bool (default) or ``[*B]`` int64 with
  ``categorical_action_encoding=True``; actions are ``0 up, 1 down, 2 left, 3 right``.
- ``("next", "reward")`` ``[*B, 1]`` float32; ``"done"``, ``"terminated"``, ``"truncated"``
  ``[*B, 1]`` bool.

Resetting to given states: ``env.reset(TensorDict({"state": s}, batch_size=env.batch_size),
set_state=True)`` starts the (masked, with ``"_reset"``) sub-environments in states ``s``
instead of drawing from P0 (TorchRL's deterministic-reset protocol; ``env.rollout(...,
set_state=True, auto_reset=True, tensordict=...)`` works too).

Speed: tables are precomputed (flat ``next_state``, cumulative probabilities in float32 with
one uniform draw per stochastic step, counted with one ``searchsorted``, P0 over its support,
an ``[S, *obs]`` observation table up to 4M elements, whose rows of at most 8 bytes (index,
coords) are looked up as one integer each). ``rand_action`` and ``maybe_reset`` (the
auto-reset of ``rollout``/``Collector``) are overridden with lean versions that give the same
results as EnvBase's generic ones, and the generic post-step completion is skipped (``_step``
returns complete, spec-shaped entries) unless ``env.run_type_checks`` is set. The per-step
code avoids per-call overheads that rival the kernels at these sizes (0-dim tensor operands
instead of Python numbers, shapes as unpacked ints). On the paper grid at B = 4096 a step
with one-hot actions costs about 1.8x a bare torch loop over the same tables, 1.5x with
categorical ones (``benchmarks/env_throughput.py``).

Examples:
    >>> from neural_samm.samdp import GridEnv, paper_grid
    >>> env = GridEnv(paper_grid(), batch_size=(8,), seed=0)
    >>> td = env.rollout(5)
    >>> td["observation"].shape, td["next", "reward"].shape
    (torch.Size([8, 5, 2]), torch.Size([8, 5, 1]))
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from torch import Tensor
from torchrl.data import Bounded, Categorical, Composite, OneHot, Unbounded
from torchrl.envs import EnvBase

from .grid import ACTION_NAMES, OBSERVATION_MODES, GridWorld
from .tabular import TabularSAMDP

__all__ = ["REWARD_TIMINGS", "GridEnv", "check_obs_mode", "default_reward", "grid_reward",
           "transition_cdf"]

#: when a step pays its reward (module docs; the gymnasium env takes the same option)
REWARD_TIMINGS = ("arrival", "departure")

# An observation table [S, *obs] is precomputed when it has at most this many elements;
# larger grids observe on the fly with grid.observe.
_OBS_TABLE_LIMIT = 1 << 22

# One-hot bool actions over 4 actions, read 4 bytes at a time as an int32, are 1, 2**8, 2**16
# or 2**24 (little-endian); their residues mod 11 ("codes") are 1, 3, 9, 5. GridEnv keeps its
# transition tables indexed by s * 11 + code as well, so a one-hot action costs one remainder
# kernel (argmax over a last dimension of 4 is several times slower). Codes of rows that are
# not one-hot map to action 0, as argmax of an all-False row does.
_ONE_HOT_MOD = 11
_ONE_HOT_LUT = torch.zeros(_ONE_HOT_MOD, dtype=torch.int64)  # code -> action
_ONE_HOT_LUT[torch.tensor([1, 3, 9, 5])] = torch.arange(4)
_ONE_HOT_BITS = torch.tensor([1, 1 << 8, 1 << 16, 1 << 24], dtype=torch.int32)  # action -> row
_LITTLE_ENDIAN = sys.byteorder == "little"

# integer dtype of each row size in bytes (observation rows read as one integer each)
_ROW_DTYPES = {1: torch.uint8, 2: torch.int16, 4: torch.int32, 8: torch.int64}

# 0-dim (CPU) operands of the step's elementwise ops: a Python number is wrapped into a
# tensor at every call, which costs more than the op itself at small sizes
_MOD_I32 = torch.tensor(_ONE_HOT_MOD, dtype=torch.int32)
_ONE_I64 = torch.tensor(1, dtype=torch.int64)

if hasattr(TensorDict, "_new_unsafe"):  # skips the per-key checks of the constructor
    _new_td = TensorDict._new_unsafe
else:  # pragma: no cover - older tensordict
    _new_td = TensorDict


def check_obs_mode(obs_mode: str) -> str:
    """Return ``obs_mode`` if it is one of :data:`OBSERVATION_MODES`, else raise ValueError."""
    if obs_mode not in OBSERVATION_MODES:
        raise ValueError(f"obs_mode must be one of {', '.join(OBSERVATION_MODES)}; "
                         f"got {obs_mode!r}")
    return obs_mode


def default_reward(grid: GridWorld, device: torch.device | str | None = None) -> Tensor:
    """``[S]`` float32 default state reward: +1 on the goal, -1 on danger cells, 0 elsewhere."""
    r = torch.zeros(grid.num_states, dtype=torch.float32, device=device)
    r[grid.danger_mask(device)] = -1.0
    r[grid.goal_state] = 1.0
    return r


def grid_reward(grid: GridWorld, reward, device: torch.device | str | None = None,
                dtype: torch.dtype = torch.float32) -> Tensor:
    """Validate a per-state reward (``None``: :func:`default_reward`) as ``[S]`` ``dtype``.

    Raises:
        ValueError: naming ``reward`` when it is not a finite ``[S]`` vector.
    """
    if reward is None:
        return default_reward(grid, device).to(dtype)
    try:
        r = torch.as_tensor(reward, dtype=dtype, device=device)
    except (TypeError, ValueError, RuntimeError) as e:
        raise ValueError(f"reward must be a per-state reward [S]=[{grid.num_states}] of "
                         f"numbers: {e}") from None
    if r.shape != (grid.num_states,):
        raise ValueError(f"reward must be a per-state reward [S]=[{grid.num_states}], "
                         f"got shape {tuple(r.shape)}")
    if not bool(torch.isfinite(r).all()):
        raise ValueError("reward must be finite")
    return r.clone()


def transition_cdf(prob: Tensor) -> Tensor:
    """``[S, A, M]`` cumulative outcome probabilities for inverse-CDF sampling (any
    ``[..., M]`` table of rows that sum to 1: a policy ``[S, A]``, P0 ``[S]``).

    Outcome ``m = #{k : cdf[s, a, k] <= u}`` for ``u ~ U[0, 1)``. The entries from the last
    outcome with positive probability on are set to 2, so rounding in the cumulative sum
    can never select a zero-probability (padding) outcome.
    """
    M = prob.shape[-1]
    positive = prob > 0
    last = M - 1 - positive.flip(-1).to(torch.int8).argmax(-1, keepdim=True)  # [S, A, 1]
    ks = torch.arange(M, device=prob.device)
    return torch.where(ks >= last, 2.0, prob.cumsum(-1)).to(prob.dtype)


def initial_cdf(initial: Tensor) -> tuple[Tensor, Tensor]:
    """P0 over its support for inverse-CDF sampling: ``([K] states, [K] cumulative
    probabilities)``, the last set to 2 so a uniform draw in [0, 1) never passes it."""
    support = (initial > 0).nonzero().squeeze(1)
    cdf = initial[support].cumsum(0)
    cdf[-1] = 2.0
    return support.contiguous(), cdf.contiguous()


def _check_max_steps(max_steps) -> int | None:
    if max_steps is None:
        return None
    if isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 1:
        raise ValueError(f"max_steps must be an int >= 1 or None, got {max_steps!r}")
    return max_steps


class GridEnv(EnvBase):
    """Batched TorchRL environment of a grid-world SA-MDP (see the module docstring).

    Args:
        grid: the :class:`GridWorld` spec.
        batch_size: number of grids stepped at once, e.g. ``()`` or ``(4096,)`` (``[*B]``).
        obs_mode: ``"index"``, ``"coords"``, ``"one_hot"`` or ``"image"``.
        reward: ``[S]`` per-state reward R(s), collected in the true state the agent acts
            from; default :func:`default_reward` (+1 goal, -1 danger, 0 elsewhere).
        max_steps: episode length limit (``truncated``), ``None`` for no limit.
        categorical_action_encoding: ``Categorical(4)`` actions instead of one-hot.
        reward_timing: ``"departure"`` (default: the step pays the reward of the state left)
            or ``"arrival"`` (of the state arrived at; arriving at a terminal state ends the
            episode; module docs).
        device: where the tables and tensordicts live.
        seed: seed of the env's ``torch.Generator`` (``None``: a random seed).

    Attributes:
        grid, samdp: the spec and its :class:`TabularSAMDP` (on ``device``).
        action_names: ``("up", "down", "left", "right")``.
        reward_table: ``[S]`` float32 R(s).

    Raises:
        ValueError: naming the field (``obs_mode``, ``reward``, ``max_steps``, ``grid``,
            ``reward_timing``).
    """

    _supports_set_state = True
    action_names = ACTION_NAMES

    def __init__(self, grid: GridWorld, *, batch_size: Sequence[int] | torch.Size = (),
                 obs_mode: str = "coords", reward: Tensor | None = None,
                 max_steps: int | None = 100, categorical_action_encoding: bool = False,
                 reward_timing: str = "departure", device: torch.device | str = "cpu",
                 seed: int | None = None) -> None:
        if not isinstance(grid, GridWorld):
            raise ValueError(f"grid must be a GridWorld, got {type(grid).__name__}")
        if reward_timing not in REWARD_TIMINGS:
            raise ValueError(f"reward_timing must be one of {', '.join(REWARD_TIMINGS)}; got "
                             f"{reward_timing!r}")
        self.reward_timing = reward_timing
        self._arrival = reward_timing == "arrival"
        self.obs_mode = check_obs_mode(obs_mode)
        self.max_steps = max_steps  # (validated by the setter)
        super().__init__(device=device, batch_size=torch.Size(batch_size))
        dev = self.device
        self.grid = grid
        self.samdp: TabularSAMDP = grid.build(device=dev)
        self.categorical_action_encoding = bool(categorical_action_encoding)
        self.reward_table = grid_reward(grid, reward, dev)
        self._build_tables()
        self._make_specs()
        self._rng = torch.Generator(device=dev)
        if seed is None:
            self._rng.seed()
        else:
            self.set_seed(seed)

    @property
    def max_steps(self) -> int | None:
        """Episode length limit (``truncated``), ``None`` for no limit."""
        return self._max_steps

    @max_steps.setter
    def max_steps(self, value: int | None) -> None:
        self._max_steps = _check_max_steps(value)
        self._max_steps_t = (None if self._max_steps is None  # 0-dim operand of the step
                             else torch.tensor(self._max_steps, dtype=torch.int64))

    # ---------------------------------------------------------------- tables and specs
    def _build_tables(self) -> None:
        m, dev = self.samdp, self.device
        S, A, M = m.next_state.shape
        self._S, self._A, self._M = S, A, M
        self._next_flat = m.next_state.reshape(-1).contiguous()  # [S*A*M]
        cdf = transition_cdf(m.prob).to(torch.float32)
        self._cdf = cdf.reshape(S * A, M).contiguous()  # [S*A, M]
        self._terminal = m.terminal.contiguous()  # [S]
        self._has_terminal = bool(m.terminal.any())
        # P0 over its support only: [K] states and their cumulative probabilities
        support, init_cdf = initial_cdf(m.initial)
        self._init_support, self._init_cdf = support, init_cdf.to(torch.float32)
        self._one_hot_lut = _ONE_HOT_LUT.to(dev)
        self._eye = torch.eye(A, dtype=torch.bool, device=dev)  # [A, A] one-hot rows
        self._fast_one_hot = (not self.categorical_action_encoding) and A == 4 and _LITTLE_ENDIAN
        if self._fast_one_hot:  # tables indexed by s * 11 + code (see _ONE_HOT_MOD)
            sa = (torch.arange(S, device=dev).unsqueeze(1) * A + self._one_hot_lut).reshape(-1)
            self._next_code = m.next_state.reshape(S * A, M)[sa].reshape(-1)  # [S*11*M]
            self._cdf_code = self._cdf[sa].contiguous()  # [S*11, M]
            self._one_hot_bits = _ONE_HOT_BITS.to(dev)
        self._obs_shape = {"index": (), "coords": (2,), "one_hot": (S,),
                           "image": (3, self.grid.rows, self.grid.cols)}[self.obs_mode]
        obs_numel = S * max(1, int(torch.Size(self._obs_shape).numel()))
        states = torch.arange(S, device=dev)
        self._obs_table = (self.grid.observe(states, self.obs_mode).to(dev)
                           .reshape(S, -1).contiguous()
                           if obs_numel <= _OBS_TABLE_LIMIT else None)  # [S, D] or None
        # Rows of 1, 2, 4 or 8 bytes (index, coords) as one integer each: [S] (a 1-D
        # index_select is several times faster than a 2-D one); None: 2-D rows
        self._obs_rows, self._obs_dtype = None, None
        if self._obs_table is not None:
            row_bytes = self._obs_table.shape[1] * self._obs_table.element_size()
            if self._obs_table.shape[1] == 1:
                self._obs_rows = self._obs_table.reshape(S)
            elif row_bytes in _ROW_DTYPES:
                self._obs_rows = self._obs_table.view(_ROW_DTYPES[row_bytes]).reshape(S)
                self._obs_dtype = self._obs_table.dtype
        # whether the lookup for [N] states is already [N, *obs] (no view needed): [N] rows
        # of one integer for obs shape (), [N, D] rows for obs shape (D,)
        if self._obs_rows is not None:
            self._obs_flat_shaped = self._obs_dtype is None and self._obs_shape == ()
        else:
            self._obs_flat_shaped = len(self._obs_shape) == 1

    def _observe(self, states: Tensor) -> Tensor:
        """``[*B]`` states -> ``[*B, *obs]`` observations (``grid.observe`` semantics)."""
        if self._obs_table is None:
            return self.grid.observe(states, self.obs_mode)
        flat = states.dim() == 1
        idx = states if flat else states.reshape(-1)
        if self._obs_rows is not None:  # one integer per row, viewed back as the obs dtype
            out = self._obs_rows.index_select(0, idx)
            if self._obs_dtype is not None:
                out = out.view(self._obs_dtype)  # [N * D]
        else:
            out = self._obs_table.index_select(0, idx)  # [N, D]
        if flat:  # (a shape as unpacked ints: a tuple or torch.Size argument is slower)
            return out if self._obs_flat_shaped else out.view(-1, *self._obs_shape)
        return out.view((*states.shape, *self._obs_shape))

    def _make_specs(self) -> None:
        B, dev, g, S = self.batch_size, self.device, self.grid, self._S
        self._B, self._col, self._dev = B, torch.Size((*B, 1)), dev  # cached for _step
        self._flat_batch = len(B) == 1  # [N] state tensors need no reshape
        if self.obs_mode == "index":
            obs = Bounded(0, S - 1, shape=B, dtype=torch.int64, device=dev)
        elif self.obs_mode == "coords":
            high = torch.tensor([g.rows - 1, g.cols - 1], dtype=torch.float32, device=dev)
            obs = Bounded(torch.zeros_like(high).expand(*B, 2), high.expand(*B, 2),
                          shape=(*B, 2), dtype=torch.float32, device=dev)
        elif self.obs_mode == "one_hot":
            obs = Bounded(0.0, 1.0, shape=(*B, S), dtype=torch.float32, device=dev)
        else:
            obs = Bounded(0.0, 1.0, shape=(*B, 3, g.rows, g.cols), dtype=torch.float32,
                          device=dev)
        self.observation_spec = Composite(
            observation=obs,
            state=Bounded(0, S - 1, shape=B, dtype=torch.int64, device=dev),
            step_count=Unbounded(shape=(*B, 1), dtype=torch.int64, device=dev),
            shape=B, device=dev)
        if self.categorical_action_encoding:
            self.action_spec = Categorical(self._A, shape=B, dtype=torch.int64, device=dev)
        else:
            self.action_spec = OneHot(self._A, shape=(*B, self._A), device=dev)
        self.reward_spec = Unbounded(shape=(*B, 1), dtype=torch.float32, device=dev)
        flag = Categorical(2, shape=(*B, 1), dtype=torch.bool, device=dev)
        self.done_spec = Composite(done=flag.clone(), terminated=flag.clone(),
                                   truncated=flag.clone(), shape=B, device=dev)

    # ---------------------------------------------------------------- EnvBase hooks
    def _set_seed(self, seed: int | None) -> None:
        if seed is None:
            self._rng.seed()
        else:
            self._rng.manual_seed(int(seed))

    def _sample_initial(self, n: int) -> Tensor:
        """``[n]`` states drawn from P0 (inverse CDF over P0's support, one uniform each)."""
        if self._init_support.numel() == 1:
            return self._init_support.expand(n).clone()
        u = torch.rand(n, generator=self._rng, device=self._dev)
        # #{k : cdf[k] <= u} (the cdf is non-decreasing) in one kernel
        return self._init_support.index_select(
            0, torch.searchsorted(self._init_cdf, u, right=True))

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        """Fresh episodes for the sub-envs in ``"_reset"`` (all of them when it is absent).

        New states are drawn from P0, one uniform per reset sub-env, or, with
        ``reset(..., set_state=True)``, taken from ``tensordict["state"]``. Sub-envs outside
        the mask keep the ``state``, ``step_count`` and done flags they came in with (when the
        input lacks them, ``EnvBase.reset`` merges them back from its own input). Exactly one
        uniform is drawn per reset sub-env, so the generic and the fast
        (:meth:`maybe_reset`) auto-reset paths produce the same episodes.
        """
        B, dev = self.batch_size, self.device
        td = tensordict
        given = None
        if kwargs.get("set_state") and td is not None and "state" in td.keys():
            given = self._given_states(td.get("state"))
        mask = None if td is None else td.get("_reset", None)
        old = None if td is None else td.get("state", None)
        count = torch.zeros((*B, 1), dtype=torch.int64, device=dev)
        flags = torch.zeros((*B, 1), dtype=torch.bool, device=dev)
        done, terminated, truncated = flags, flags.clone(), flags.clone()
        if mask is None or bool(mask.all()):
            state = given if given is not None else self._sample_initial(B.numel()).view(B)
        else:  # partial reset: sub-envs outside the mask keep what they came in with
            mask = mask.to(device=dev, dtype=torch.bool).reshape(B)
            col = mask.reshape(*B, 1)
            if old is None:  # (EnvBase.reset passes only "_reset" and merges old values back)
                old = self._init_support[:1].expand(B)
            if given is not None:
                state = torch.where(mask, given, old)
            else:
                state = old.masked_scatter(mask, self._sample_initial(int(mask.sum())))
            old_count = td.get("step_count", None)
            if old_count is not None:
                count = old_count.masked_fill(col, 0)
            done, terminated, truncated = (
                td.get(k).masked_fill(col, False) if k in td.keys() else flags.clone()
                for k in ("done", "terminated", "truncated"))
        return _new_td({"observation": self._observe(state), "state": state,
                        "step_count": count, "done": done, "terminated": terminated,
                        "truncated": truncated}, batch_size=B, device=dev)

    def _given_states(self, state: Tensor) -> Tensor:
        state = torch.as_tensor(state, device=self.device)
        if state.dtype not in (torch.int64, torch.int32, torch.int16, torch.uint8):
            raise ValueError(f"state must hold integer state indices, got {state.dtype}")
        state = state.to(torch.int64).reshape(self.batch_size)
        if state.numel() and (int(state.min()) < 0 or int(state.max()) >= self._S):
            raise ValueError(f"state must be in [0, {self._S}), got values in "
                             f"[{int(state.min())}, {int(state.max())}]")
        return state

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        # Hot path: shapes go to view/zeros as unpacked ints (a torch.Size or tuple argument
        # costs a few microseconds more per call), and [N] tensors are not reshaped when the
        # batch is one-dimensional.
        B, col, dev = self._B, self._col, self._dev
        s = tensordict.get("state")
        a = tensordict.get("action")
        if not self._flat_batch:
            s = s.reshape(-1)  # [N], N = prod(B)
        code = self._one_hot_code(a) if self._fast_one_hot else None
        if code is not None:  # rows of the code tables: s * 11 + code
            idx = torch.add(code, s, alpha=_ONE_HOT_MOD)
            next_flat, cdf = self._next_code, self._cdf_code
        else:  # rows s * A + a
            if not self.categorical_action_encoding:
                a = self._decode_one_hot(a)
            elif not self._flat_batch or a.dim() != 1:
                a = a.reshape(-1)
            idx = torch.add(a, s, alpha=self._A)
            next_flat, cdf = self._next_flat, self._cdf
        if self._M == 1:
            nxt = next_flat.index_select(0, idx)
        else:  # inverse CDF with one uniform draw per sub-env: m = #{k : cdf[k] <= u}
            u = torch.rand(idx.shape[0], 1, generator=self._rng, device=dev)
            m = torch.searchsorted(cdf.index_select(0, idx), u, right=True).view(-1)
            nxt = next_flat.index_select(0, torch.add(m, idx, alpha=self._M))
        left = self._terminal.index_select(0, s) if self._has_terminal else None
        if not self._arrival:  # the state left pays, and a terminal one ends the episode
            paid, ends = s, left
        elif left is None:
            paid, ends = nxt, None
        else:  # the arrived-at state pays; a terminal start pays its own reward and ends
            paid, ends = torch.where(left, s, nxt), left | self._terminal.index_select(0, nxt)
        reward = self.reward_table.index_select(0, paid).view(*col)
        count = tensordict.get("step_count") + _ONE_I64
        if ends is None:
            terminated = torch.zeros(*col, dtype=torch.bool, device=dev)
        else:
            terminated = ends.view(*col)
        if self._max_steps_t is None:
            truncated = torch.zeros(*col, dtype=torch.bool, device=dev)
            done = terminated.clone()
        else:
            truncated = count >= self._max_steps_t
            done = terminated | truncated
        if not self._flat_batch:
            nxt = nxt.view(B)
        return _new_td({"observation": self._observe(nxt), "state": nxt, "step_count": count,
                        "reward": reward, "done": done, "terminated": terminated,
                        "truncated": truncated}, batch_size=B, device=dev)

    def _step_proc_data(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        # ``_step`` already returns the reward and every done key with their spec shapes (the
        # env is batch-locked), so EnvBase's generic completion/reshaping is skipped; with
        # ``run_type_checks`` the generic path (and its checks) runs.
        if self.run_type_checks:
            return super()._step_proc_data(next_tensordict)
        return next_tensordict

    @staticmethod
    def _one_hot_code(action: Tensor) -> Tensor | None:
        """``[*B, 4]`` contiguous bool one-hot -> ``[N]`` int32 codes, else ``None``."""
        if action.dtype != torch.bool or not action.is_contiguous():
            return None
        try:
            return action.view(torch.int32).reshape(-1).remainder(_MOD_I32)
        except RuntimeError:  # storage offset not 4-byte aligned
            return None

    def _decode_one_hot(self, action: Tensor) -> Tensor:
        """``[*B, A]`` one-hot actions -> ``[N]`` int64 action indices."""
        if self._fast_one_hot:
            code = self._one_hot_code(action)
            if code is not None:
                return self._one_hot_lut.index_select(0, code)
        if action.dtype == torch.bool:
            action = action.view(torch.uint8)
        return action.argmax(-1).reshape(-1)

    def rand_action(self, tensordict: TensorDictBase | None = None) -> TensorDictBase:
        """Uniform random actions (a fast path of ``EnvBase.rand_action``; global torch RNG)."""
        B = self.batch_size
        a = torch.randint(self._A, B, device=self._dev)
        if self._fast_one_hot:  # int32 rows with one byte set, viewed as 4 bools
            a = self._one_hot_bits.index_select(0, a if a.dim() == 1 else a.reshape(-1))
            a = a.view(torch.bool).view(*B, self._A)
        elif not self.categorical_action_encoding:
            a = self._eye.index_select(0, a.reshape(-1)).view(*B, self._A)
        if tensordict is None:
            return _new_td({"action": a}, batch_size=B, device=self.device)
        tensordict.set("action", a)
        return tensordict

    def maybe_reset(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Reset the sub-envs that are done, in place (a fast path of ``EnvBase.maybe_reset``).

        Gives the same result as the generic path (``reset`` with ``"_reset" = done``, which
        draws the same random numbers) without its per-key merging, which costs more than
        a step at large batch sizes.
        """
        done = tensordict.get("done", None)
        state = tensordict.get("state", None)
        count = tensordict.get("step_count", None)
        if done is None or state is None or count is None:
            return super().maybe_reset(tensordict)
        col = self._col
        mask = done.reshape(-1) if self._flat_batch else done.reshape(self._B)
        n = int(torch.count_nonzero(mask))
        if n == 0:
            return tensordict
        state = state.masked_scatter(mask, self._sample_initial(n))
        count = count.masked_fill(done if done.shape == col else mask.view(col), 0)
        # three distinct (non-overlapping) flags from one allocation: consumers may write in
        # place
        done, terminated, truncated = torch.zeros(3, *col, dtype=torch.bool,
                                                  device=self._dev).unbind(0)
        tensordict.update({"observation": self._observe(state), "state": state,
                           "step_count": count, "done": done, "terminated": terminated,
                           "truncated": truncated})
        return tensordict

    def __repr__(self) -> str:
        g = self.grid
        return (f"GridEnv({g.rows}x{g.cols}, batch_size={tuple(self.batch_size)}, "
                f"obs_mode={self.obs_mode!r}, max_steps={self.max_steps}, "
                f"terminal_goal={g.terminal_goal}, device={self.device})")
