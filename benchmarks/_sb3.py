"""stable-baselines3, the DQN anchor, run from the peers' own virtualenv (``bash
peers/make_venv.sh sb3``; it pins other versions of gymnasium than the project, so it is
never imported here): the interpreter to use and one training run of ``peers/sb3_dqn.py``.

Run as scripts (``python benchmarks/NAME.py``), the benchmarks find this module beside them.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

__all__ = ["PEER_HELP", "peer_python", "run_sb3"]

ROOT = Path(__file__).resolve().parents[1]
#: the ``--peer`` option's help
PEER_HELP = ("python of the peers' virtualenv (default peers/.venv-sb3/bin/python when it "
             "exists; 'none': skip stable-baselines3)")


def peer_python(arg: str | None) -> str | None:
    """The peers' interpreter: ``arg`` itself, or the default venv's when ``arg`` is None
    and it exists; ``None`` when there is none or ``arg`` is ``'none'``."""
    if arg is None:
        default = ROOT / "peers" / ".venv-sb3" / "bin" / "python"
        return str(default) if default.exists() else None
    return None if arg == "none" else arg


def run_sb3(python: str, *, seed: int, frames: int, episodes: int, envs: int = 1,
            eval_every: int = 0, eval_episodes: int = 5, threads: int = 1) -> dict:
    """One ``peers/sb3_dqn.py`` run (its docstring has the arguments); its JSON line."""
    cmd = [python, str(ROOT / "peers" / "sb3_dqn.py"), "--seed", str(seed), "--frames",
           str(frames), "--episodes", str(episodes), "--envs", str(envs), "--eval-every",
           str(eval_every), "--eval-episodes", str(eval_episodes), "--threads", str(threads)]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        tail = (proc.stderr.strip().splitlines() or ["(no stderr)"])[-1]
        raise RuntimeError(f"peers/sb3_dqn.py failed ({python}): {tail}")
    return json.loads(proc.stdout.strip().splitlines()[-1])
