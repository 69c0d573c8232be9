"""The docs site builds without warnings, and the how-to code runs and says what it claims."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parent.parent


def test_docs_site_builds_with_warnings_as_errors(tmp_path):
    pytest.importorskip("mkdocs")
    pytest.importorskip("mkdocstrings")
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    out = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-q",
                          "-f", str(ROOT / "mkdocs.yml"), "-d", str(tmp_path / "site")],
                         cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    api = (tmp_path / "site" / "api" / "index.html").read_text(encoding="utf-8")
    assert "samm_irl" in api and "best_response" in api  # mkdocstrings rendered the API
    for page in ("concepts", "howto", "equations", "config", "results"):
        assert (tmp_path / "site" / page / "index.html").exists(), page


def _python_blocks(path: Path) -> list[str]:
    return re.findall(r"```python\n(.*?)```", path.read_text(encoding="utf-8"), flags=re.S)


def test_howto_code_runs_and_recovers_the_documented_weights():
    from neural_samm.registry import ADVERSARIES

    blocks = _python_blocks(ROOT / "docs" / "howto.md")
    assert len(blocks) == 3
    ns_adv: dict = {}
    try:
        exec(compile(blocks[0], "howto-adversary", "exec"), ns_adv)
        row = ns_adv["nu"].dense()[0]
        # hand-worked: state 0 of the paper grid has B(0) = {0, 1, 5}
        assert torch.allclose(row[[0, 1, 5]], torch.tensor([0.7, 0.15, 0.15],
                                                           dtype=torch.float64))
        assert torch.allclose(ns_adv["nu"].dense().sum(1), torch.ones(25, dtype=torch.float64))
    finally:
        if "stay" in ADVERSARIES.names():
            ADVERSARIES.unregister("stay")
    ns_feat: dict = {}
    exec(compile(blocks[1], "howto-features", "exec"), ns_feat)
    w, true = ns_feat["w"], torch.tensor([1.0, -0.5], dtype=torch.float64)
    assert torch.allclose(w / w.norm(), true / true.norm(), atol=1e-3)
    assert "(0.894, -0.447)" in (ROOT / "docs" / "howto.md").read_text(encoding="utf-8")


def test_howto_atla_code_runs_and_no_round_beats_the_exact_optimal_adversary():
    from neural_samm.samdp.operators import policy_evaluation_dense

    block = _python_blocks(ROOT / "docs" / "howto.md")[2]
    ns: dict = {}
    exec(compile(block, "howto-atla", "exec"), ns)
    rounds = ns["alternation"].rounds
    assert [r.frames for r in rounds] == [512, 1024]
    m = ns["grid"].build()
    for r in rounds:  # the exact optimum is the minimum over the adversaries, which
        # include the learned one and showing each state as itself
        assert r.optimal_value <= min(r.learned_value, r.clean_value) + 1e-9
        assert abs(r.clean_value - float(policy_evaluation_dense(
            m, r.policy, ns["reward"].double()).value)) < 1e-8
    clean = float(policy_evaluation_dense(m, ns["final"], ns["reward"].double()).value)
    assert ns["worst"] <= clean + 1e-9  # showing each state as itself is one adversary


def test_concepts_randomness_example_runs_as_described():
    (block,) = _python_blocks(ROOT / "docs" / "concepts.md")
    ns: dict = {}
    exec(compile(block, "concepts-randomness", "exec"), ns)
    assert not torch.equal(ns["first"].state, ns["second"].state)  # the generator advanced
    from neural_samm.data import sample_demonstrations

    again = sample_demonstrations(ns["m"], ns["pi"], episodes=4, max_steps=10, seed=0)
    assert torch.equal(again.state, ns["first"].state)  # seed=0 == a generator seeded 0
