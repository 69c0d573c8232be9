"""The command line's run directories and errors (neural_samm.rundir, neural_samm.cli): an
earlier run is never overwritten or mixed without --overwrite, a failed or refused run
leaves nothing behind, every error is one line with a documented exit code."""

from __future__ import annotations

import hashlib
import json
import shutil
from pathlib import Path

import pytest

from neural_samm.cli import main
from neural_samm.config import ConfigError
from neural_samm.rundir import claimed_run_dir

FAST = ["--quiet", "irl.iterations=2"]


def _listing(path):
    return sorted(p.name for p in path.iterdir())


def test_an_earlier_run_is_refused_and_replaced_only_with_overwrite(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["irl", "--out", str(out), *FAST]) == 0
    first = json.loads((out / "metrics.json").read_text())
    assert main(["irl", "--out", str(out), *FAST, "irl.iterations=3"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"neural-samm: command line: --out {out}: holds an earlier run; pass "
                   "--overwrite to replace it"]
    assert json.loads((out / "metrics.json").read_text()) == first  # untouched
    # overrides after the options are read too; the replaced run is the new one
    assert main(["irl", "--out", str(out), "--quiet", "--overwrite", "irl.iterations=3"]) == 0
    assert json.loads((out / "metrics.json").read_text())["iterations"] == 3
    assert _listing(tmp_path) == ["run"]  # no partial or old sibling, no lock


def test_a_failed_run_leaves_nothing_and_an_overwrite_that_fails_keeps_the_old(tmp_path,
                                                                               capsys):
    out = tmp_path / "run"
    assert main(["irl", "--out", str(out), "--quiet", "env.kind=cartpole"]) == 2
    assert "env.kind: cartpole has no tabular model" in capsys.readouterr().err
    assert _listing(tmp_path) == []
    assert main(["irl", "--out", str(out), *FAST]) == 0
    before = (out / "metrics.json").read_bytes()
    assert main(["irl", "--out", str(out), "--quiet", "--overwrite", "env.kind=cartpole"]) == 2
    assert (out / "metrics.json").read_bytes() == before
    assert _listing(tmp_path) == ["run"]


def test_unexpected_errors_are_one_line_and_debug_shows_the_traceback(tmp_path, capsys,
                                                                       monkeypatch):
    import neural_samm.jobs.irl as irl_job

    def broken(cfg, out_dir, progress=True):
        (out_dir / "config.yaml").write_text("half a run\n")
        raise RuntimeError("the solver diverged\nsecond line")

    monkeypatch.setattr(irl_job, "run_irl", broken)
    assert main(["irl", "--out", str(tmp_path / "r"), "--quiet"]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["neural-samm irl: RuntimeError: the solver diverged (--debug shows the "
                   "traceback)"]
    assert _listing(tmp_path) == []
    with pytest.raises(RuntimeError, match="diverged"):
        main(["irl", "--out", str(tmp_path / "r"), "--quiet", "--debug"])
    assert _listing(tmp_path) == []


@pytest.mark.parametrize("argv, message", [
    (["irl", "--out", ""], "--out: an empty path"),
    (["irl", "name=../escape"], "name: '../escape' is not a plain name"),
    (["irl", "name=/abs"], "is not a plain name"),
    (["irl", "--config", "missing.yaml"], "--config missing.yaml: no such file"),
    (["train-expert", "--resume", "--out", "m", "env.kind=cartpole"], "--resume: m has no "
                                                                      "checkpoint"),
    (["train-expert", "--resume", "--overwrite", "--out", "m", "env.kind=cartpole"],
     "--resume and --overwrite: continue the run in the directory or replace it, not both"),
    (["irl", "adversary.kind=critic", "adversary.pgd_steps=5000"],
     "adversary.pgd_steps: 5000 is out of range; must be an integer in [1, 1000]"),
])
def test_refusals_name_the_argument_and_exit_2(tmp_path, monkeypatch, capsys, argv, message):
    monkeypatch.chdir(tmp_path)
    assert main([*argv, "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
    assert _listing(tmp_path) == []


@pytest.mark.parametrize("flag, value", [("--episodes", "1000000000"),
                                         ("--pgd-steps", "1000000000")])
def test_evaluate_sizes_are_bounded_at_parse_time(tmp_path, capsys, flag, value):
    with pytest.raises(SystemExit) as stop:
        main(["evaluate", "--model", "models/cartpole_dqn", "--out", str(tmp_path / "e"),
              flag, value])
    assert stop.value.code == 2
    assert f"argument {flag}: an int in [1, " in capsys.readouterr().err
    assert _listing(tmp_path) == []


def test_out_on_a_file_and_bad_worker_counts_are_refused(tmp_path, capsys):
    f = tmp_path / "f"
    f.write_text("x")
    assert main(["irl", "--out", str(f), "--quiet"]) == 2
    assert "is a file, not a directory" in capsys.readouterr().err
    for workers in ("0", "-3", "two"):
        with pytest.raises(SystemExit) as e:
            main(["ablate", "--workers", workers])
        assert e.value.code == 2
    with pytest.raises(SystemExit):
        main(["irl", "--frobnicate"])


def test_a_second_run_into_the_same_directory_is_refused_while_one_runs(tmp_path):
    out = tmp_path / "run"
    with claimed_run_dir(str(out), "x") as work:
        (work / "a").write_text("1")
        with pytest.raises(ConfigError, match="another run is writing it"):
            with claimed_run_dir(str(out), "x", overwrite=True):
                pass
        assert not out.exists()  # a new run appears only when it succeeds
    assert _listing(out) == ["a"] and _listing(tmp_path) == ["run"]


def test_a_resumable_job_works_in_place_and_keeps_its_checkpoint_when_interrupted(tmp_path):
    out, ckpt = tmp_path / "m", "checkpoints/ckpt.pt"
    with pytest.raises(KeyboardInterrupt):
        with claimed_run_dir(str(out), "x", resume=False, keep=ckpt) as work:
            assert work == out
            (work / "config.yaml").write_text("name: x\n")
            (work / "checkpoints").mkdir()
            (work / ckpt).write_text("frames 256")
            raise KeyboardInterrupt
    assert _listing(out) == ["checkpoints", "config.yaml"]  # kept for --resume
    with claimed_run_dir(str(out), "x", resume=True, keep=ckpt) as work:
        (work / "card.yaml").write_text("done")
    assert _listing(out) == ["card.yaml", "checkpoints", "config.yaml"]
    with pytest.raises(ConfigError, match="--overwrite to replace it or --resume"):
        with claimed_run_dir(str(out), "x", resume=False, keep=ckpt):
            pass
    before = _tree_bytes(out)
    with pytest.raises(RuntimeError):  # --overwrite of a resumable job, failing early:
        with claimed_run_dir(str(out), "x", overwrite=True, resume=False, keep=ckpt) as work:
            assert _listing(work) == []  # it starts from an empty directory
            (work / "config.yaml").write_text("name: y\n")
            raise RuntimeError("no checkpoint yet")
    assert _tree_bytes(out) == before  # the earlier run is back, byte for byte
    assert _listing(tmp_path) == ["m"]  # and nothing beside it
    with pytest.raises(KeyboardInterrupt):  # once the new run has a checkpoint, it stands
        with claimed_run_dir(str(out), "x", overwrite=True, resume=False, keep=ckpt) as work:
            (work / "config.yaml").write_text("name: y\n")
            (work / "checkpoints").mkdir()
            (work / ckpt).write_text("frames 512")
            raise KeyboardInterrupt
    assert _listing(out) == ["checkpoints", "config.yaml"]
    assert (out / ckpt).read_text() == "frames 512"
    assert _listing(tmp_path) == ["m"]
    with claimed_run_dir(str(out), "x", overwrite=True, resume=False, keep=ckpt) as work:
        (work / "card.yaml").write_text("new")  # a successful overwrite: only the new run
    assert _listing(out) == ["card.yaml"] and _listing(tmp_path) == ["m"]


def test_an_interrupt_while_a_failed_overwrite_is_removed_keeps_the_earlier_run(
        tmp_path, monkeypatch):
    """The earlier run is put back by renames before anything is removed: a second Ctrl-C
    during the removal (here: the removal itself raising) used to leave it hidden in
    .OUT.old-*/run and OUT holding the failed run's leftovers."""
    import neural_samm.rundir as rundir

    out = tmp_path / "m"
    out.mkdir()
    (out / "config.yaml").write_text("name: earlier\n")
    before = _tree_bytes(out)

    def interrupted(path):
        raise KeyboardInterrupt

    monkeypatch.setattr(rundir, "_remove", interrupted)
    with pytest.raises(KeyboardInterrupt):
        with claimed_run_dir(str(out), "x", overwrite=True, resume=False, keep="ckpt") as work:
            (work / "tb").mkdir()
            raise RuntimeError("failed")
    assert _tree_bytes(out) == before


def _tree_bytes(root: Path) -> dict:
    return {str(p.relative_to(root)): p.read_bytes() if p.is_file() else None
            for p in sorted(root.rglob("*"))}


def test_a_dangling_symbolic_link_as_out_is_refused(tmp_path, capsys):
    """It ran the whole job, then failed to rename its run onto the link (exit 1) and left
    its partial sibling."""
    (tmp_path / "o").symlink_to(tmp_path / "nowhere")
    assert main(["irl", "--out", str(tmp_path / "o"), *FAST]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "is a symbolic link to" in err[0] and "nowhere" in err[0], err
    assert _listing(tmp_path) == ["o"] and (tmp_path / "o").is_symlink()


def test_a_refused_run_leaves_no_directory_it_made(tmp_path):
    out = tmp_path / "a" / "b" / "run"
    with pytest.raises(ConfigError):
        with claimed_run_dir(str(out), "x"):
            raise ConfigError(["demos.source: refused inside the claim"], "c.yaml")
    assert _listing(tmp_path) == []
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "keep.txt").write_text("mine")
    with pytest.raises(RuntimeError):
        with claimed_run_dir(str(out), "x", resume=False):
            raise RuntimeError("failed")
    assert _listing(tmp_path / "a") == ["keep.txt"]  # what was there before stays
    with claimed_run_dir(str(out), "x") as work:
        (work / "config.yaml").write_text("ok")
    assert _listing(out) == ["config.yaml"]


def test_train_expert_overwrite_refused_by_its_config_keeps_the_earlier_run(tmp_path, capsys,
                                                                            monkeypatch):
    monkeypatch.chdir(tmp_path)
    earlier = tmp_path / "m"
    earlier.mkdir()
    (earlier / "config.yaml").write_text("name: earlier\n")
    (earlier / "metrics.json").write_text("{}")
    config = str(Path(__file__).resolve().parents[1] / "configs" / "expert_grid_critic.yaml")
    argv = ["train-expert", "--config", config, "--out", "m", "--overwrite", "--quiet",
            "env.reward_on=believed"]
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "env.reward_on: a deep grid expert" in err[0], err
    assert _listing(earlier) == ["config.yaml", "metrics.json"]
    assert (earlier / "config.yaml").read_text() == "name: earlier\n"
    assert _listing(tmp_path) == ["m"]


def test_ablate_overwrite_with_failed_cells_keeps_the_earlier_run(tmp_path, capsys,
                                                                  monkeypatch):
    out = tmp_path / "ab"
    cell = ["ablate.feature_sets=[paper_grid]", "ablate.seeds=1", "ablate.methods=[samm]",
            "irl.iterations=2", "--quiet", "--workers", "1", "--out", str(out)]
    assert main(["ablate", "ablate.adversaries=[uniform]", *cell]) == 0
    before = _tree_bytes(out)
    capsys.readouterr()
    _critic_cells_fail(monkeypatch)
    assert main(["ablate", "ablate.adversaries=[uniform, critic]", "--overwrite", *cell]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert "the earlier run in" in err[-1] and "is kept" in err[-1], err
    assert _tree_bytes(out) == before
    kept = [p for p in tmp_path.iterdir() if p.name != "ab"]
    assert [p.name.startswith(".ab.failed-") for p in kept] == [True], kept
    assert str(kept[0]) in err[-1]  # the new run's finished cells, kept and named
    cells = json.loads((kept[0] / "cells.json").read_text())
    assert [c["adversary"] for c in cells if c.get("error") is None] == ["uniform"], cells


def test_a_lock_left_by_a_killed_run_is_taken_over(tmp_path):
    import subprocess
    import sys

    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True, check=True).stdout.strip()
    (tmp_path / "run.lock").write_text(f"{dead}\n")
    with claimed_run_dir(str(tmp_path / "run"), "x") as work:
        (work / "a").write_text("1")
    assert _listing(tmp_path) == ["run"]
    (tmp_path / "run2.lock").write_text(f"{__import__('os').getpid()}\n")  # alive: refused
    with pytest.raises(ConfigError, match="another run is writing it"):
        with claimed_run_dir(str(tmp_path / "run2"), "x"):
            pass


# directories a run may not take (issue 13) -----------------------------------------------
ROOT = Path(__file__).resolve().parents[1]
MODEL = ROOT / "models" / "grid_critic_dqn"
G3 = ["env.rows=3", "env.cols=3", "env.goal=[2,2]", "env.danger=[[1,1]]",
      "env.initial=[[0,0,1.0]]"]


def _tree(root) -> dict:
    """Every path under ``root`` with its bytes' hash (a directory as ``dir``)."""
    return {str(p.relative_to(root)): "dir" if p.is_dir() else
            hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted(root.rglob("*"))}


def _refused(argv, message, capsys, root) -> None:
    """``argv`` exits 2 with one line holding ``message`` and changes nothing under root."""
    before = _tree(root)
    assert main(argv) == 2, argv
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
    assert _tree(root) == before


@pytest.mark.parametrize("job, model, out, extra, message", [
    ("irl", "m", "m", ["--overwrite"], "--out m: is the model directory m this job reads"),
    ("irl", "m", "m/run", [], "--out m/run: lies inside the model directory m this job reads"),
    ("irl", "d/m", "d", ["--overwrite"], "--out d: holds the model directory d/m"),
    ("evaluate", "m", "m", ["--overwrite"], "--out m: is the model directory m"),
    ("evaluate", "m", "m/eval", [], "--out m/eval: lies inside the model directory m"),
    ("evaluate", "m", "link", ["--overwrite"], "--out link: is the model directory m"),
])
def test_a_job_never_writes_into_the_model_directory_it_reads(tmp_path, monkeypatch, capsys,
                                                              job, model, out, extra, message):
    """irl --out m --overwrite used to replace the model it read by its run (the card and
    every .pt file gone); evaluate's likewise; a run inside or around it mixed it."""
    monkeypatch.chdir(tmp_path)
    shutil.copytree(MODEL, tmp_path / model)
    (tmp_path / "link").symlink_to(model)
    argv = (["irl", "--quiet", "--config", str(ROOT / "configs" / "irl_grid_critic_dqn.yaml"),
             f"demos.source={model}", "irl.iterations=2"] if job == "irl" else
            ["evaluate", "--quiet", "--model", model, "--episodes", "1"])
    _refused([*argv, "--out", out, *extra], message, capsys, tmp_path)


@pytest.mark.parametrize("job", ["irl", "train-expert"])
@pytest.mark.parametrize("out, message", [(".", "--out .: is the current directory"),
                                          ("..", "--out ..: holds the current directory")])
def test_out_is_never_the_current_directory_or_a_parent(tmp_path, monkeypatch, capsys, job,
                                                        out, message):
    """--out . --overwrite used to fail renaming '.' and leave ..partial-/..old- siblings
    (irl) or delete the directory's files (train-expert)."""
    (tmp_path / "w").mkdir()
    (tmp_path / "w" / "keep.txt").write_text("mine")
    monkeypatch.chdir(tmp_path / "w")
    config = ["--config", str(ROOT / "configs" / "expert_grid_critic.yaml")] \
        if job == "train-expert" else []
    _refused([job, "--quiet", *config, "--out", out, "--overwrite"], message, capsys, tmp_path)


def test_overwrite_replaces_only_an_earlier_run(tmp_path, monkeypatch, capsys):
    """--overwrite of a directory that is not a run of this project, or that holds the
    run's own --config, is refused (it used to delete them); an earlier run is replaced."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "d").mkdir()
    (tmp_path / "d" / "c.yaml").write_text("name: mine\n")
    _refused(["irl", "--config", "d/c.yaml", *FAST, *G3, "--out", "d", "--overwrite"],
             "--out d: holds this run's --config d/c.yaml", capsys, tmp_path)
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("mine")
    _refused(["irl", *FAST, *G3, "--out", "mine", "--overwrite"],
             "--out mine: holds notes.txt, which no neural-samm job writes", capsys, tmp_path)
    _refused(["irl", *FAST, *G3, "--out", "mine"], "holds notes.txt", capsys, tmp_path)
    (tmp_path / "tbonly" / "tb").mkdir(parents=True)
    _refused(["irl", *FAST, *G3, "--out", "tbonly", "--overwrite"],
             "--out tbonly: holds no config.yaml or evaluation.json", capsys, tmp_path)
    assert main(["irl", *FAST, *G3, "--out", "run"]) == 0
    (tmp_path / "run" / "notes.txt").write_text("added by hand")
    _refused(["irl", *FAST, *G3, "--out", "run", "--overwrite"], "holds notes.txt", capsys,
             tmp_path)
    (tmp_path / "run" / "notes.txt").unlink()
    assert main(["irl", *FAST, *G3, "--out", "run", "--overwrite"]) == 0
    (tmp_path / "empty").mkdir()
    assert main(["irl", *FAST, *G3, "--out", "empty", "--overwrite"]) == 0
    assert (tmp_path / "empty" / "metrics.json").is_file()


@pytest.mark.parametrize("job", ["irl", "train-expert", "evaluate"])
def test_out_under_a_file_says_the_parent_is_a_file(tmp_path, monkeypatch, capsys, job):
    """It used to be reported as a lock conflict (mkdir's FileExistsError)."""
    monkeypatch.chdir(tmp_path)
    (tmp_path / "f").write_text("x")
    argv = {"irl": ["irl", *G3], "train-expert": [
        "train-expert", "--config", str(ROOT / "configs" / "expert_grid_critic.yaml")],
        "evaluate": ["evaluate", "--model", str(MODEL)]}[job]
    _refused([*argv, "--quiet", "--out", "f/sub"], "--out f/sub: f is a file, not a directory",
             capsys, tmp_path)


# errors of the command line ------------------------------------------------------------------
def _critic_cells_fail(monkeypatch):
    """Make every cell of the critic adversary fail (its expert raises), in this process
    (the tests run sweeps with --workers 1); the other kinds run as usual."""
    import neural_samm.jobs.ablate as ablate_job
    import neural_samm.jobs.reproduce as reproduce_job

    real = reproduce_job.train_expert

    def train_expert(problem, adversary, **kw):
        if adversary == "critic":
            raise ValueError("the critic expert failed on purpose: a reason of one line")
        return real(problem, adversary, **kw)

    monkeypatch.setattr(reproduce_job, "train_expert", train_expert)
    monkeypatch.setattr(ablate_job, "train_expert", train_expert)


def test_a_failed_reproduce_cell_is_reported_with_its_whole_reason(tmp_path, capsys,
                                                                   monkeypatch):
    """The reason used to follow a newline and the CLI kept only the first line."""
    _critic_cells_fail(monkeypatch)
    out = tmp_path / "out"
    assert main(["reproduce", "--quiet", "--workers", "1", *G3, "irl.iterations=2",
                 "reproduce.adversaries=[critic]", "reproduce.methods=[samm]",
                 "reproduce.seeds=1", "--out", str(out)]) == 1
    err = [ln for ln in capsys.readouterr().err.strip().splitlines() if "->" not in ln]
    assert len(err) == 1, err
    assert "1 of 1 reproduction cells failed; the first (critic, seed 0): ValueError: " \
           "the critic expert failed on purpose: a reason of one line" in err[0], err
    assert "Traceback" not in err[0] and _listing(tmp_path) == []


def test_a_failed_ablate_cell_is_reported_on_stderr(tmp_path, capsys, monkeypatch):
    """ablate exited 1 with an empty stderr: the reason was only in the stdout report."""
    _critic_cells_fail(monkeypatch)
    out = tmp_path / "out"
    assert main(["ablate", "--quiet", "--workers", "1", *G3, "irl.iterations=2",
                 "ablate.feature_sets=[paper_grid]", "ablate.adversaries=[critic]",
                 "ablate.methods=[samm]", "ablate.seeds=1", "--out", str(out)]) == 1
    err = [ln for ln in capsys.readouterr().err.strip().splitlines() if "->" not in ln]
    assert len(err) == 1, err
    assert err[0].startswith("neural-samm ablate: 1 cell(s) failed; the first (paper_grid / "
                             "critic / seed 0): ValueError: the critic expert failed"), err
    assert str(out / "failures.json") in err[0]
    assert (out / "failures.json").is_file()  # the other cells' run is kept


def test_an_adversary_the_reward_setting_cannot_pay_is_refused_naming_it(tmp_path, capsys):
    """The learned adversary is paid the true state's reward: with env.reward_on believed
    irl failed with a ValueError (exit 1) and sweeps failed that cell after the others."""
    for argv in (["irl", "adversary.kind=learned"],
                 ["reproduce", "reproduce.adversaries=[uniform, learned]"],
                 ["ablate", "ablate.adversaries=[learned]"]):
        _refused([*argv, "--quiet", "--out", str(tmp_path / "out")],
                 "env.reward_on: 'believed', but the learned adversary", capsys, tmp_path)
    # a section the job does not read is not checked: irl runs with a sweep list naming it
    assert main(["irl", "reproduce.adversaries=[uniform, learned]", *FAST, "--out",
                 str(tmp_path / "irl")]) == 0


@pytest.mark.parametrize("job", ["irl", "reproduce", "ablate"])
def test_gamma_0_is_refused_by_the_irl_jobs(tmp_path, capsys, job):
    """At gamma 0 every policy has the initial distribution's feature expectations: SAMM
    stopped with "mu~_E equals mu~^(0) within tol" (irl), a truncated message (reproduce)
    or an empty stderr (ablate)."""
    _refused([job, "--quiet", *G3, "env.gamma=0", "--out", str(tmp_path / "out")],
             "env.gamma: 0 gives every policy the feature expectations of the initial "
             "distribution", capsys, tmp_path)


@pytest.mark.parametrize("seed", [str(2**70), str(2**63), "-1", "x"])
def test_evaluate_seed_beyond_int64_is_refused_at_parse_time(tmp_path, capsys, seed):
    """2**70 used to fail in the rollouts: "Overflow when unpacking long long"."""
    with pytest.raises(SystemExit) as e:
        main(["evaluate", "--model", str(MODEL), "--seed", seed, "--out", str(tmp_path / "o")])
    assert e.value.code == 2
    assert "argument --seed: an int in [0, 9223372036854775807]" in capsys.readouterr().err
    assert _listing(tmp_path) == []


def test_empty_attacks_and_experts_out_are_refused(tmp_path, capsys):
    """evaluate --attacks , wrote an empty evaluation.json; experts ignored --out."""
    _refused(["evaluate", "--quiet", "--model", str(MODEL), "--attacks", ",", "--out",
              str(tmp_path / "o")], "--attacks: ',' names no attack", capsys, tmp_path)
    for flag in (["--out", str(tmp_path / "o")], ["--overwrite"]):
        _refused(["experts", *G3, *flag], f"{flag[0]}: experts prints its table and writes "
                                          "no run directory", capsys, tmp_path)


def test_warnings_are_one_line_on_stderr(tmp_path, capsys):
    assert main(["irl", "--quiet", "--out", str(tmp_path / "r"), "true_weights=[0,0,0,0,0]",
                 "irl.iterations=2"]) == 0
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(err) == 1, err
    assert err[0].startswith("neural-samm: UserWarning: the true reward is 0 in every state")


def test_leftovers_of_a_killed_writer_are_removed_by_the_next_run(tmp_path):
    """A SIGKILL during a checkpoint write leaves its temporary file in the resumable run;
    the next writer (holding the lock) removes it and nothing else; a killed run's hidden
    partial sibling is kept (it holds what that run finished)."""
    target = tmp_path / "run"
    partial = tmp_path / ".run.partial-abc123"
    partial.mkdir()
    (partial / "cells.partial.jsonl").write_text("{}\n")
    ckpt = target / "checkpoints"
    ckpt.mkdir(parents=True)
    (target / "config.yaml").write_text("name: run\n")
    (ckpt / "dqn_checkpoint.pt").write_bytes(b"whole")
    tmp = ckpt / ".dqn_checkpoint.pt.q1w2e3.tmp"
    tmp.write_bytes(b"half")
    with claimed_run_dir(str(target), "run", resume=True,
                         keep="checkpoints/dqn_checkpoint.pt") as work:
        assert work == target
    assert not tmp.exists() and (ckpt / "dqn_checkpoint.pt").read_bytes() == b"whole"
    assert (partial / "cells.partial.jsonl").is_file()
