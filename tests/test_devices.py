"""The ``device`` key: its syntax, its resolution on this machine, and what follows a device.

No test here needs a GPU. Where CUDA itself would be needed, the tests check what can be
checked without it: the resolution rules (with ``torch.cuda`` patched), that a problem moved
to another device leaves no table behind (on PyTorch's ``meta`` device), and that a refused
``cuda`` run writes nothing. ``benchmarks/gpu.py`` compares CUDA with the CPU on a GPU.
"""

from __future__ import annotations

import dataclasses
import os

import pytest
import torch

from neural_samm.cli import main
from neural_samm.config import ConfigError, ExperimentConfig, parse_config
from neural_samm.devices import (
    DeviceError,
    check_spec,
    cpu_state_dict,
    module_device,
    resolve_device,
)
from neural_samm.jobs.build import build_problem, run_device
from neural_samm.jobs.pool import run_cells

NO_CUDA = not torch.cuda.is_available()


@pytest.mark.parametrize("spec", ["auto", "cpu", "cuda", "cuda:0", "cuda:12"])
def test_spec_accepted(spec):
    assert check_spec(spec) == spec
    assert parse_config({"device": spec}).device == spec


@pytest.mark.parametrize("spec", ["gpu", "CUDA", "cuda:", "cuda:-1", "mps", "", 0, None])
def test_spec_refused_in_one_line(spec):
    with pytest.raises(ConfigError) as info:
        parse_config({"device": spec})
    (line,) = info.value.errors
    assert line.startswith("device: must be one of auto | cpu | cuda | cuda:N")


def test_resolution_without_cuda(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert resolve_device("cpu") == torch.device("cpu")
    assert resolve_device("auto") == torch.device("cpu")
    with pytest.raises(DeviceError, match=r"^device: cuda:1 asked for, but torch finds no "
                                          r"CUDA device on this machine .*use cpu or auto$"):
        resolve_device("cuda:1")


def test_resolution_with_two_cuda_devices(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "device_count", lambda: 2)
    assert resolve_device("auto") == torch.device("cuda", 0)
    assert resolve_device("cuda") == torch.device("cuda", 0)
    assert resolve_device("cuda:1") == torch.device("cuda", 1)
    with pytest.raises(DeviceError, match=r"device: cuda:2 asked for, but this machine has 2 "
                                          r"CUDA devices \(cuda:0\.\.cuda:1\)"):
        resolve_device("cuda:2")
    assert resolve_device("cpu") == torch.device("cpu")


def test_run_device_is_a_config_error(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    with pytest.raises(ConfigError) as info:
        run_device(ExperimentConfig(name="exp", device="cuda"))
    assert str(info.value).startswith("exp: device: cuda asked for")


@pytest.mark.skipif(not NO_CUDA, reason="checks the refusal on a machine without CUDA")
@pytest.mark.parametrize("job", ["irl", "reproduce", "ablate", "experts", "train-expert"])
def test_cli_refuses_a_missing_device_and_writes_nothing(job, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    args = [job, "device=cuda"] + ([] if job == "experts" else ["--out", str(tmp_path / "r")])
    assert main(args) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "device: cuda asked for, but torch finds no CUDA device" in err[0]
    assert os.listdir(tmp_path) == []


def test_auto_on_this_machine_is_the_cpu_run_bitwise():
    if not NO_CUDA:
        pytest.skip("auto is the GPU here")
    from neural_samm.jobs.pipeline import run_experiment

    runs = []
    for device in ("cpu", "auto"):
        cfg = ExperimentConfig(device=device)
        problem = build_problem(cfg)
        assert problem.device == torch.device("cpu")
        irl = cfg.irl.model_copy(update={"iterations": 3})
        runs.append(run_experiment(problem, "critic", "samm", irl, cfg.demos, seed=1))
    assert torch.equal(runs[0].w, runs[1].w)


@pytest.mark.parametrize("features", [{}, {"kind": "learned", "encoder": "mlp", "dim": 4,
                                           "pretrain": "none"}], ids=["paper", "learned"])
def test_problem_to_moves_every_table(features):
    """Every tensor of the problem (and a learned feature map's parameters) on the target
    device: PyTorch's ``meta`` device stands in for a GPU (no data, but a device of its own)."""
    problem = build_problem(parse_config({"features": features} if features else {}))
    moved = problem.to("meta")
    tensors = {f.name: getattr(moved, f.name) for f in dataclasses.fields(moved)
               if isinstance(getattr(moved, f.name), torch.Tensor)}
    assert {"features", "true_features", "true_weights", "true_reward",
            "observations"} <= set(tensors)
    assert all(t.device.type == "meta" for t in tensors.values())
    samdp = moved.samdp
    assert all(getattr(samdp, f.name).device.type == "meta" for f in dataclasses.fields(samdp)
               if isinstance(getattr(samdp, f.name), torch.Tensor))
    if features:
        assert module_device(moved.feature_map).type == "meta"
        assert module_device(problem.feature_map).type == "cpu"  # the original stays put
    assert problem.to("cpu") is problem


def test_module_device_and_cpu_state_dict():
    assert module_device(torch.nn.ReLU()) == torch.device("cpu")
    net = torch.nn.Linear(2, 3).to("meta")
    assert module_device(net).type == "meta"
    bn = torch.nn.BatchNorm1d(3, affine=False)  # buffers only
    assert module_device(bn) == torch.device("cpu")
    state = cpu_state_dict(torch.nn.Linear(2, 3))
    assert set(state) == {"weight", "bias"} and all(t.device.type == "cpu"
                                                    for t in state.values())


def _pid(_):
    return os.getpid()


def test_cells_on_a_cuda_device_run_in_this_process():
    """One process owns the GPU (a forked child cannot use CUDA): workers=2 runs in-process."""
    results = run_cells(_pid, [(0,), (1,), (2,)], workers=2, progress=False,
                        device=torch.device("cuda"))
    assert [r.value for r in results] == [os.getpid()] * 3
    forked = run_cells(_pid, [(0,), (1,)], workers=2, progress=False, device="cpu")
    assert all(r.ok for r in forked)


def test_q_network_called_on_its_own_device():
    """An attack calls the Q-network with the env's observations on the network's device and
    returns the Q-values where the observations live (identity on one device, gradients
    flow through)."""
    from neural_samm.adversaries.env_attacks import check_q_network

    net = torch.nn.Linear(2, 3).double()
    q = check_q_network(net)
    x = torch.randn(4, 2, dtype=torch.float64, requires_grad=True)
    out = q(x)
    assert torch.equal(out, net(x)) and out.device == x.device
    out.sum().backward()
    assert torch.allclose(x.grad, net.weight.sum(0).expand(4, 2))
    assert q.weight is net.weight  # attributes reach the module

    class Probe(torch.nn.Module):  # on meta: what device does it see?
        def __init__(self):
            super().__init__()
            self.w = torch.nn.Parameter(torch.zeros(2, 3, device="meta"))
            self.seen = None

        def forward(self, obs):
            self.seen = obs.device
            return obs @ self.w

    probe = Probe()
    with pytest.raises(NotImplementedError):  # meta -> cpu has no data to copy back
        check_q_network(probe)(torch.ones(1, 2))
    assert probe.seen.type == "meta"


@pytest.mark.slow
def test_gpu_benchmark_dry_run_on_the_cpu():
    """``benchmarks/gpu.py`` runs end to end (on the CPU here: a dry run) and compares each
    piece with the CPU: on the CPU itself every difference is exactly zero."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    out = subprocess.run([sys.executable, str(root / "benchmarks" / "gpu.py"), "--device",
                          "cpu", "--quick"], capture_output=True, text=True, check=True,
                         cwd=root, timeout=900)
    report = json.loads(out.stdout)
    assert report["dry_run"] is True and report["device"] == "cpu"
    assert report["optimal_adversary"][0]["max_abs_value_diff_vs_cpu"] == 0.0
    assert report["samm_irl"]["max_abs_w_diff_vs_cpu"] == 0.0
    assert report["grid_env"]["env_steps_per_s"] > 0
    assert {"cpu_seconds", "device_seconds", "cpu_success", "device_success"} <= set(
        report["dqn"])
