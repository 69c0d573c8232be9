"""The command line's run directories and errors (neural_samm.rundir, neural_samm.cli): an
earlier run is never overwritten or mixed without --overwrite, a failed or refused run
leaves nothing behind, every error is one line with a documented exit code."""

from __future__ import annotations

import json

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
])
def test_refusals_name_the_argument_and_exit_2(tmp_path, monkeypatch, capsys, argv, message):
    monkeypatch.chdir(tmp_path)
    assert main([*argv, "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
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
    out = tmp_path / "m"
    with pytest.raises(KeyboardInterrupt):
        with claimed_run_dir(str(out), "x", resume=False, keep="ckpt") as work:
            assert work == out
            (work / "ckpt").write_text("frames 256")
            raise KeyboardInterrupt
    assert _listing(out) == ["ckpt"]  # kept for --resume
    with claimed_run_dir(str(out), "x", resume=True, keep="ckpt") as work:
        (work / "card.yaml").write_text("done")
    assert _listing(out) == ["card.yaml", "ckpt"]
    with pytest.raises(ConfigError, match="--overwrite to replace it or --resume"):
        with claimed_run_dir(str(out), "x", resume=False, keep="ckpt"):
            pass
    with pytest.raises(RuntimeError):  # --overwrite of a resumable job, failing early
        with claimed_run_dir(str(out), "x", overwrite=True, resume=False, keep="ckpt"):
            raise RuntimeError("no checkpoint yet")
    assert not out.exists()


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
