"""Independent brute-force oracles for the SA-MDP tests (plain numpy, no library code).

Conventions (the library's documented semantics, re-derived here from scratch):

- ``P [S, A, S]`` dense transitions, ``K [S, S]`` adversary kernel nu(o | s),
  ``pi [S, A]`` observation policy pi(a | o), ``R [S]`` state reward.
- The agent in true state s is shown o ~ K[s], acts a ~ pi[o], the world moves on s.
- A terminal state pays its reward and then the episode ends (no successor).
- ``reward_on="true_state"`` pays R(s); ``"believed"`` pays sum_o K[s, o] R(o).
"""

from __future__ import annotations

import itertools

import numpy as np

# ---------------------------------------------------------------- random problems


def random_problem(rng: np.random.Generator, S: int, A: int, *, outcomes: int = 2,
                   max_b: int = 3, terminal: bool = False, gamma: float = 0.9,
                   include_self: bool = True):
    """A random dense SA-MDP: ``(P, P0, gamma, B, term)``.

    Every (s, a) has ``1..outcomes`` random successors; B(s) has 1..max_b states (s first
    when ``include_self``); with ``terminal`` one or two states are terminal.
    """
    P = np.zeros((S, A, S))
    for s in range(S):
        for a in range(A):
            k = int(rng.integers(1, outcomes + 1))
            succ = rng.choice(S, size=k, replace=False)
            w = rng.random(k) + 0.1
            P[s, a, succ] = w / w.sum()
    p0 = rng.random(S) + 0.05
    p0 /= p0.sum()
    B = []
    for s in range(S):
        k = int(rng.integers(1, max_b + 1))
        others = [t for t in range(S) if t != s]
        extra = rng.choice(others, size=k - 1, replace=False).tolist() if k > 1 else []
        B.append([s, *extra] if include_self else rng.choice(S, size=k, replace=False)
                 .tolist())
    term = np.zeros(S, dtype=bool)
    if terminal:
        term[rng.choice(S, size=int(rng.integers(1, 3)), replace=False)] = True
    return P, p0, gamma, B, term


def random_policy(rng: np.random.Generator, S: int, A: int) -> np.ndarray:
    x = rng.random((S, A)) + 0.05
    return x / x.sum(1, keepdims=True)


def random_kernel(rng: np.random.Generator, B) -> np.ndarray:
    """A random stochastic kernel supported on B(s) (every entry of B(s) positive)."""
    S = len(B)
    K = np.zeros((S, S))
    for s, b in enumerate(B):
        w = rng.random(len(b)) + 0.1
        K[s, b] = w / w.sum()
    return K


def deterministic_kernel(shown, S: int) -> np.ndarray:
    K = np.zeros((S, S))
    K[np.arange(S), np.asarray(shown)] = 1.0
    return K


# ---------------------------------------------------------------- exact evaluation


def effective_transitions(P, pi, K, term=None) -> np.ndarray:
    """``[S, S]``: P_{pi o nu}(t | s) = sum_o K[s,o] sum_a pi[o,a] P[s,a,t] (0 from terminal)."""
    S = P.shape[0]
    pi_eff = K @ pi  # [S, A]
    Pe = np.einsum("sa,sat->st", pi_eff, P)
    if term is not None:
        Pe = Pe * (~np.asarray(term, dtype=bool))[:, None]
    assert Pe.shape == (S, S)
    return Pe


def effective_reward(R, K, reward_on: str) -> np.ndarray:
    return K @ R if reward_on == "believed" else np.asarray(R, dtype=float)


def evaluate(P, pi, K, R, gamma, term=None, reward_on="true_state") -> np.ndarray:
    """``[S]`` V = (I - gamma P_eff)^{-1} R_eff."""
    S = P.shape[0]
    Pe = effective_transitions(P, pi, K, term)
    return np.linalg.solve(np.eye(S) - gamma * Pe, effective_reward(R, K, reward_on))


def q_values(P, V, R_eff, gamma, term=None) -> np.ndarray:
    ev = np.einsum("sat,t->sa", P, V)
    if term is not None:
        ev = ev * (~np.asarray(term, dtype=bool))[:, None]
    return R_eff[:, None] + gamma * ev


def occupancy(P, pi, K, p0, gamma, term=None) -> np.ndarray:
    """``[S]`` d = sum_t gamma^t Pr(s_t = s) from p0."""
    S = P.shape[0]
    Pe = effective_transitions(P, pi, K, term)
    return np.linalg.solve(np.eye(S) - gamma * Pe.T, p0)


# ---------------------------------------------------------------- batched brute force


def batched_values(P, pi_eff, R_eff, gamma, term=None) -> np.ndarray:
    """``[N, S]`` values of N true-state policies ``pi_eff [N, S, A]`` with rewards
    ``R_eff [N, S]`` (or ``[S]``)."""
    N, S, _ = pi_eff.shape
    Pe = np.einsum("nsa,sat->nst", pi_eff, P)
    if term is not None:
        Pe = Pe * (~np.asarray(term, dtype=bool))[None, :, None]
    M = np.eye(S)[None] - gamma * Pe
    R_eff = np.broadcast_to(R_eff, (N, S))
    return np.linalg.solve(M, R_eff[..., None])[..., 0]


def all_adversaries(B) -> np.ndarray:
    """``[N, S]`` every deterministic adversary (shown state per true state) in prod B(s)."""
    n = int(np.prod([len(b) for b in B]))
    assert n <= 50_000, f"{n} adversaries: too many to enumerate"
    return np.array(list(itertools.product(*B)), dtype=np.int64).reshape(-1, len(B))


def all_deterministic_policies(S: int, A: int) -> np.ndarray:
    """``[A^S, S]`` every deterministic policy as an action per state."""
    return np.array(list(itertools.product(range(A), repeat=S)), dtype=np.int64)


def adversary_values(P, pi, R, gamma, B, term=None, reward_on="true_state"):
    """Values ``[N, S]`` of ``pi`` under every deterministic adversary, and the adversaries."""
    advs = all_adversaries(B)
    pi_eff = pi[advs]  # [N, S, A]: pi(. | shown(s))
    R = np.asarray(R, dtype=float)
    R_eff = R[advs] if reward_on == "believed" else R[None, :]
    return batched_values(P, pi_eff, R_eff, gamma, term), advs


def worst_case_values(P, pi, R, gamma, B, term=None, reward_on="true_state") -> np.ndarray:
    """``[S]`` elementwise min over every deterministic adversary of V_{pi o nu}."""
    V, _ = adversary_values(P, pi, R, gamma, B, term, reward_on)
    return V.min(0)


def deterministic_policy_values(P, K, R, gamma, term=None, reward_on="true_state",
                                chunk: int = 16384) -> tuple[np.ndarray, np.ndarray]:
    """Values ``[A^S, S]`` of every deterministic observation policy under kernel K."""
    S, A, _ = P.shape
    acts = all_deterministic_policies(S, A)
    R_eff = effective_reward(R, K, reward_on)
    out = np.empty((acts.shape[0], S))
    eye = np.eye(A)
    for i in range(0, acts.shape[0], chunk):
        onehot = eye[acts[i:i + chunk]]  # [n, S(obs), A]
        pi_eff = np.einsum("so,noa->nsa", K, onehot)
        out[i:i + chunk] = batched_values(P, pi_eff, R_eff, gamma, term)
    return out, acts


def deterministic_rso_values(P, R, gamma, B, p0, term=None, reward_on="true_state"):
    """For every deterministic policy, ``P0 . min_nu V_{pi o nu}`` (its RSO objective)."""
    S, A, _ = P.shape
    acts = all_deterministic_policies(S, A)
    advs = all_adversaries(B)
    eye = np.eye(A)
    R = np.asarray(R, dtype=float)
    R_eff = R[advs] if reward_on == "believed" else np.broadcast_to(R, advs.shape)
    out = np.empty(acts.shape[0])
    for i, act in enumerate(acts):
        pi = eye[act]
        pi_eff = pi[advs]
        V = batched_values(P, pi_eff, R_eff, gamma, term)
        out[i] = p0 @ V.min(0)
    return out, acts


# ---------------------------------------------------------------- hand-written grid


MOVES = {0: (-1, 0), 1: (1, 0), 2: (0, -1), 3: (0, 1)}


def grid_by_hand(rows, cols, goal, initial, slip, radius, perturb_goal, terminal_goal):
    """Dense ``P [S, 4, S]``, ``P0``, sets ``B(s)`` and terminal flags with plain loops."""
    S = rows * cols

    def idx(r, c):
        return r * cols + c

    def clip(r, c):
        return min(max(r, 0), rows - 1), min(max(c, 0), cols - 1)

    g = idx(*goal)
    P = [[[0.0] * S for _ in range(4)] for _ in range(S)]
    for r in range(rows):
        for c in range(cols):
            s = idx(r, c)
            for a in range(4):
                if s == g:
                    P[s][a][g] = 1.0
                    continue
                for b in range(4):
                    p = (1.0 - slip) if a == b else slip / 3.0
                    if p == 0.0:
                        continue
                    dr, dc = MOVES[b]
                    P[s][a][idx(*clip(r + dr, c + dc))] += p
    p0 = [0.0] * S
    for r, c, p in initial:
        p0[idx(r, c)] += p
    B = []
    for r in range(rows):
        for c in range(cols):
            s = idx(r, c)
            if s == g and not perturb_goal:
                B.append({s})
                continue
            b = {s}
            for k in range(1, radius + 1):
                for dr, dc in MOVES.values():
                    b.add(idx(*clip(r + k * dr, c + k * dc)))
            B.append(b)
    term = [terminal_goal and s == g for s in range(S)]
    return np.array(P), np.array(p0), B, np.array(term)
