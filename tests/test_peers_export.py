"""The export of demonstrations and tables to imitation's and seals' formats round-trips
(issue 12, "Tests"): what imitation 1.0.1 and seals read from the ``.npz`` that
``benchmarks/peers_adversarial.py`` writes is the project's world and demonstrations.

Slow, and skipped when the peers' virtualenv is absent (``bash peers/make_venv.sh
imitation``): imitation pins other versions of gymnasium and SB3 than the project's.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
PEER = ROOT / "peers" / ".venv-imitation" / "bin" / "python"

pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(not PEER.exists(), reason="no peers/.venv-imitation "
                                 "(bash peers/make_venv.sh imitation)")]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_imitation_reads_back_the_exported_world_and_demonstrations(tmp_path, seed):
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        from peers_adversarial import peer_tables, record_demonstrations
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    from neural_samm.config import parse_config
    from neural_samm.jobs.build import build_problem
    from neural_samm.jobs.experts import train_expert

    problem = build_problem(parse_config({"seed": seed}))
    expert = train_expert(problem, "uniform", seed=seed)
    demos, final_true, final_shown = record_demonstrations(problem, expert, episodes=7,
                                                           max_steps=12, seed=seed)
    tables = peer_tables(problem, demos, final_true, final_shown, obs=problem.features,
                         budget=0, seed=seed, algorithms=[], variants=["true", "shown"])
    src, dst = tmp_path / "in.npz", tmp_path / "out.npz"
    np.savez(src, **tables, roundtrip=1)
    proc = subprocess.run([str(PEER), str(ROOT / "peers" / "imitation_adversarial.py"),
                           str(src), str(dst)], capture_output=True, text=True, check=False)
    assert proc.returncode == 0, proc.stderr[-3000:]
    back = dict(np.load(dst))

    m = problem.samdp
    np.testing.assert_array_equal(back["P"], m.dense_transitions().numpy())
    np.testing.assert_array_equal(back["P0"], m.initial.numpy())
    assert int(back["horizon"]) == 12
    phi = problem.features.numpy().astype(np.float32)  # seals keeps observations as float32
    np.testing.assert_array_equal(back["obs"], phi)
    N, T = demos.action.shape
    for variant, states in (("true", demos.state), ("shown", demos.observed)):
        last = final_true if variant == "true" else final_shown
        path = np.concatenate([states.numpy(), last.numpy()[:, None]], 1)  # [N, T + 1]
        np.testing.assert_array_equal(back[f"traj_obs_{variant}"], phi[path])
        np.testing.assert_array_equal(back[f"traj_acts_{variant}"], demos.action.numpy())
        # the flattened transitions: (obs_t, a_t, obs_t+1), done at each episode's end
        np.testing.assert_array_equal(back[f"flat_obs_{variant}"],
                                      phi[path[:, :-1]].reshape(N * T, -1))
        np.testing.assert_array_equal(back[f"flat_next_obs_{variant}"],
                                      phi[path[:, 1:]].reshape(N * T, -1))
        np.testing.assert_array_equal(back[f"flat_acts_{variant}"],
                                      demos.action.numpy().reshape(-1))
        dones = np.zeros((N, T), dtype=bool)
        dones[:, -1] = True
        np.testing.assert_array_equal(back[f"flat_dones_{variant}"], dones.reshape(-1))
    # the shown variant differs from the true one somewhere (the adversary acted)
    assert not np.array_equal(back["traj_obs_true"], back["traj_obs_shown"])
