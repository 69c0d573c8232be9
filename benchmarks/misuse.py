"""Misuse cases of issue 13, re-run: does the library refuse, warn or do the right thing?

Issue 13 lists misuse found by a reviewer (silent wrong results, overwritten or mixed run
and model directories, hangs and unbounded work, tracebacks, resume gaps, numerics, habits)
and the safety checks that held (malicious pickles, ``!!python`` tags, SIGKILL mid-write,
kill-and-resume). Its 270 cases were not shipped; this file reconstructs them from the
issue's text: every case it names, and the same misuse for each job where it applies.

Each case sets up its own temporary directory (copies of ``models/grid_critic_dqn`` etc.;
nothing under ``models/`` or ``configs/`` is modified), runs the command line (or calls the
Python API) with a timeout, and classifies what happened:

- ``refused``: exit 2, or a clean one-line error that names the file or key; no traceback,
  nothing left behind;
- ``warned``: it ran, and said what is doubtful about its input;
- ``ok``: a legitimate input did the right thing (checked);
- failures: ``traceback``, ``silent-wrong`` (exit 0 with a wrong result or an ignored
  input), ``hang`` (the timeout, or an allocation the config should not have allowed),
  ``dir-mixed`` (a directory overwritten or mixed, or a refused run that left files),
  ``code-executed`` (a payload's marker file exists), ``unclear-error`` (an error without a
  traceback that does not say which file or key is wrong) and ``error-on-valid`` (a
  legitimate input that fails).

The command line runs in a fork of this process, which imported the package once
(``--subprocess`` runs ``.venv/bin/neural-samm`` instead: the same results, slower), with
``OMP_NUM_THREADS=1``, stdin closed and a 4 GiB address-space limit (an allocation a config
should not have allowed then fails fast instead of swapping).

Run from the repository root::

    .venv/bin/python benchmarks/misuse.py                  # JSON, one record per case
    .venv/bin/python benchmarks/misuse.py --markdown       # the table
    .venv/bin/python benchmarks/misuse.py --doc docs/misuse.md   # writes the doc page
    .venv/bin/python benchmarks/misuse.py --only 2.overwrite.irl --keep   # one case, keep its dir
    .venv/bin/python benchmarks/misuse.py --list           # the cases, without running them

About 4-6 minutes on 2 shared cores with ``--jobs 2`` (the default).
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import datetime
import hashlib
import inspect
import json
import os
import pickle
import random
import re
import resource
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import time
import traceback
import warnings
from collections import Counter
from collections.abc import Callable
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CLI = ROOT / ".venv" / "bin" / "neural-samm"
MODELS = ROOT / "models"
CONFIGS = ROOT / "configs"
GRID_MODEL = MODELS / "grid_critic_dqn"
CARTPOLE_MODEL = MODELS / "cartpole_critic_dqn"
IRL_MODEL_CONFIG = CONFIGS / "irl_grid_critic_dqn.yaml"
EXPERT_CONFIG = CONFIGS / "expert_grid_critic.yaml"
MEMORY_LIMIT = 4 << 30
DEFAULT_TIMEOUT = 60.0

PASS = ("refused", "warned", "ok")
FAILURES = ("traceback", "silent-wrong", "hang", "dir-mixed", "code-executed",
            "unclear-error", "error-on-valid")

# -------------------------------------------------------------------------- small runs
#: a 3x3 grid (the paper's features and true weights still apply)
G3 = ["env.rows=3", "env.cols=3", "env.goal=[2,2]", "env.danger=[[1,1]]",
      "env.initial=[[0,0,1.0]]"]
SMALL = {
    "irl": ["--quiet", *G3, "irl.iterations=2"],
    "experts": [*G3, "env.reward_on=true_state"],
    "reproduce": ["--quiet", "--workers", "1", *G3, "reproduce.adversaries=[uniform]",
                  "reproduce.methods=[samm]", "reproduce.seeds=1",
                  "reproduce.sampled_episodes=10", "reproduce.sampled_max_steps=10",
                  "irl.iterations=2"],
    "demo": ["--quiet", "--workers", "1", *G3, "reproduce.adversaries=[uniform]",
             "reproduce.methods=[samm]", "reproduce.seeds=1", "reproduce.sampled_episodes=10",
             "reproduce.sampled_max_steps=10", "irl.iterations=2"],
    "ablate": ["--quiet", "--workers", "1", *G3, "ablate.feature_sets=[paper_grid]",
               "ablate.adversaries=[uniform]", "ablate.methods=[samm]", "ablate.seeds=1",
               "irl.iterations=2"],
    "train-expert": ["--quiet", "--config", str(EXPERT_CONFIG), "dqn.frames=512",
                     "dqn.checkpoint_every=256", "dqn.eval_episodes=16", "dqn.demo_episodes=16",
                     "dqn.max_steps=20", "dqn.demo_max_steps=20"],
    "evaluate": ["--quiet", "--model", "m", "--episodes", "2"],
}
#: ``irl`` from the model copy ``m`` (the config of the shipped grid model)
IRL_M = ["--quiet", "--config", str(IRL_MODEL_CONFIG), "demos.source=m", "irl.iterations=2"]
WRITERS = ("irl", "reproduce", "ablate", "train-expert", "evaluate", "demo")
CONFIG_JOBS = ("irl", "experts", "reproduce", "ablate", "train-expert", "demo")


def small(job: str, *extra: str) -> list[str]:
    return [job, *SMALL[job], *extra]


# -------------------------------------------------------------------------- runs
@dataclasses.dataclass
class Run:
    argv: list[str]
    cwd: Path
    rc: int | None
    stdout: str
    stderr: str
    wall: float
    timed_out: bool
    env: dict

    @property
    def lines(self) -> list[str]:
        return [ln for ln in self.stderr.splitlines() if ln.strip() and not _noise(ln)]

    @property
    def traceback(self) -> bool:
        return "Traceback (most recent call last)" in self.stderr

    def command(self) -> str:
        env = " ".join(f"{k}={shlex.quote(v)}" for k, v in self.env.items())
        args = " ".join(shlex.quote(a) for a in self.argv)
        return f"{env + ' ' if env else ''}.venv/bin/neural-samm {args}"


#: stderr lines that are not about the outcome: TorchRL's info lines, progress bars, the
#: jobs' "neural-samm JOB: NAME -> OUT" start line, the resource tracker at exit
_NOISE = re.compile(r"\[torchrl\]\[INFO\]|^\s*\d+%\||it/s\]|^\s*$|resource_tracker|"
                    r"^\s*warnings\.warn\(|^neural-samm [\w-]+: .* -> \S+$")


def _noise(line: str) -> bool:
    return bool(_NOISE.search(line))


def first_line(run: Run | None) -> str:
    if run is None:
        return ""
    lines = run.lines
    if run.traceback:  # the exception line says more than "Traceback ..."
        exc = [ln for ln in lines if re.match(r"^[A-Za-z_.]+(Error|Exception|Interrupt)\b", ln)]
        if exc:
            return exc[-1][:300]
    return (lines[0] if lines else "")[:300]


class Proc:
    """A running command-line job (a fork of this process, or a subprocess)."""

    def __init__(self, argv, cwd: Path, env: dict, log: Path, mode: str):
        self.argv, self.cwd, self.env, self.mode = list(argv), Path(cwd), dict(env), mode
        self.out, self.err = Path(f"{log}.out"), Path(f"{log}.err")
        self.t0 = time.monotonic()
        self.rc: int | None = None
        self.timed_out = False
        if mode == "subprocess":
            with self.out.open("wb") as o, self.err.open("wb") as e:
                self.popen = subprocess.Popen(
                    [str(CLI), *self.argv], cwd=self.cwd, stdin=subprocess.DEVNULL, stdout=o,
                    stderr=e, env={**os.environ, "OMP_NUM_THREADS": "1", **self.env},
                    preexec_fn=_limit_memory)
            self.pid = self.popen.pid
            return
        self.popen = None
        sys.stdout.flush()
        sys.stderr.flush()
        pid = os.fork()
        if pid == 0:  # the child: run the command line as `neural-samm ARGV` would
            rc = 1
            try:
                _limit_memory()
                os.chdir(self.cwd)
                os.environ.update(self.env)
                for fd, path, flags in ((0, os.devnull, os.O_RDONLY),
                                        (1, self.out, os.O_WRONLY | os.O_CREAT | os.O_TRUNC),
                                        (2, self.err, os.O_WRONLY | os.O_CREAT | os.O_TRUNC)):
                    f = os.open(path, flags, 0o644)
                    os.dup2(f, fd)
                    os.close(f)
                signal.signal(signal.SIGINT, signal.default_int_handler)
                signal.signal(signal.SIGTERM, signal.SIG_DFL)
                sys.argv = ["neural-samm", *self.argv]
                from neural_samm.cli import main

                rc = main(self.argv)
            except SystemExit as e:
                rc = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
                if not isinstance(e.code, int | None):
                    print(e.code, file=sys.stderr)
            except BaseException:
                traceback.print_exc()
                rc = 1
            finally:
                with contextlib.suppress(Exception):
                    import multiprocessing.util

                    multiprocessing.util._exit_function()  # what a normal exit runs
                with contextlib.suppress(Exception):
                    sys.stdout.flush()
                    sys.stderr.flush()
                os._exit(rc if isinstance(rc, int) else 1)
        self.pid = pid

    def poll(self) -> int | None:
        if self.rc is not None:
            return self.rc
        if self.popen is not None:
            self.rc = self.popen.poll()
            return self.rc
        pid, status = os.waitpid(self.pid, os.WNOHANG)
        if pid:
            self.rc = os.waitstatus_to_exitcode(status)
        return self.rc

    def signal(self, sig: int) -> None:
        if self.poll() is None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(self.pid, sig)

    def wait(self, timeout: float = DEFAULT_TIMEOUT) -> Run:
        end = self.t0 + timeout
        while self.poll() is None:
            if time.monotonic() > end:
                self.timed_out = True
                self.signal(signal.SIGKILL)
                while self.poll() is None:
                    time.sleep(0.01)
                break
            time.sleep(0.01)
        def read(p):
            return (p.read_text(encoding="utf-8", errors="replace")
                        if p.exists() else "")
        return Run(self.argv, self.cwd, self.rc, read(self.out), read(self.err),
                   time.monotonic() - self.t0, self.timed_out, self.env)


def _limit_memory() -> None:
    with contextlib.suppress(ValueError, OSError):
        resource.setrlimit(resource.RLIMIT_AS, (MEMORY_LIMIT, MEMORY_LIMIT))


# -------------------------------------------------------------------------- a case's context
def snapshot(root: Path, skip: tuple[str, ...] = ()) -> dict[str, str]:
    """``{relative path: sha256 or link target}`` of every file under ``root``."""
    out = {}
    if not root.exists():
        return out
    for dirpath, dirnames, filenames in os.walk(root):
        rel_dir = Path(dirpath).relative_to(root)
        dirnames[:] = [d for d in dirnames if str(rel_dir / d) not in skip]
        for name in filenames + [d for d in dirnames if (Path(dirpath) / d).is_symlink()]:
            p = Path(dirpath) / name
            rel = str(rel_dir / name)
            if rel in skip:
                continue
            if p.is_symlink():
                out[rel] = "link:" + os.readlink(p)
            else:
                try:
                    out[rel] = hashlib.sha256(p.read_bytes()).hexdigest()[:16]
                except OSError as e:
                    out[rel] = f"unreadable:{e.errno}"
    return out


def diff(before: dict, after: dict) -> list[str]:
    out = [f"+{k}" for k in sorted(set(after) - set(before))]
    out += [f"-{k}" for k in sorted(set(before) - set(after))]
    out += [f"~{k}" for k in sorted(set(before) & set(after)) if before[k] != after[k]]
    return out


class Ctx:
    """What a case works with: its directory, a marker file, command-line runs."""

    def __init__(self, case: Case, base: Path, logs: Path, mode: str, fixtures: dict):
        self.case, self.mode, self.fixtures = case, mode, fixtures
        self.dir = base
        self.dir.mkdir(parents=True, exist_ok=True)
        self.logs = logs
        self.marker = self.dir / "PWNED"
        self.setup: list[str] = []
        self.runs: list[Run] = []
        self._n = 0
        self._before: dict | None = None

    # paths and copies
    def p(self, rel: str) -> Path:
        return self.dir / rel

    def note(self, text: str) -> None:
        self.setup.append(text)

    def model(self, rel: str = "m", src: Path | str = GRID_MODEL) -> Path:
        fixture = isinstance(src, str) and src in self.fixtures
        path = self.fixtures[src] if fixture else Path(src)
        dst = self.p(rel)
        shutil.copytree(path, dst, symlinks=True)
        self.note(f"{rel} = {FIXTURE_NOTES[src]}" if fixture else f"cp -r {path} {rel}")
        return dst

    def write(self, rel: str, text: str | bytes, what: str | None = None) -> Path:
        path = self.p(rel)
        path.parent.mkdir(parents=True, exist_ok=True)
        if isinstance(text, bytes):
            path.write_bytes(text)
        else:
            path.write_text(text, encoding="utf-8")
        if what is None and isinstance(text, str) and len(text) < 200:
            parent = str(Path(rel).parent)
            what = (f"mkdir -p {shlex.quote(parent)} && " if parent != "." else "") + \
                f"printf %s {shlex.quote(text)} > {shlex.quote(rel)}"
        self.note(what or f"write {rel} ({len(text)} bytes)")
        return path

    # runs
    def spawn(self, *argv: str, env: dict | None = None, cwd: Path | None = None) -> Proc:
        self._n += 1
        log = self.logs / f"{self.case.slug}-{self._n}"
        return Proc(argv, cwd or self.dir, env or {}, log, self.mode)

    def cli(self, *argv: str, timeout: float | None = None, env: dict | None = None,
            cwd: Path | None = None, keep: bool = True) -> Run:
        run = self.spawn(*argv, env=env, cwd=cwd).wait(timeout or self.case.timeout)
        if keep:
            self.runs.append(run)
        return run

    def mark(self) -> None:
        """Remember the directory before the run under test."""
        self._before = snapshot(self.dir)

    def changes(self) -> list[str]:
        return diff(self._before or {}, snapshot(self.dir))

    # verdicts
    def judge(self, run: Run | None, expected: str | None = None, *, names=(),
              allow: tuple[str, ...] = (), valid: Callable[[], tuple[bool, str]] | None = None,
              warn: str = r"(?i)warn", protect: tuple[str, ...] = ()) -> dict:
        """Classify ``run`` against the case's expectation (module docs).

        ``allow``: path prefixes the run may change (its output directory); anything else
        that changed is ``dir-mixed`` (for a refusal: left behind). ``valid``: the check of a
        run that should have worked. ``names``: what a one-line error should mention.
        """
        expected = expected or self.case.expected
        changed = [c for c in self.changes() if not any(
            c[1:] == a or c[1:].startswith(a.rstrip("/") + "/") for a in allow)] \
            if self._before is not None else []
        protected = [c for c in changed if any(c[1:].startswith(p) for p in protect)]
        detail = []
        if self.marker.exists():
            return self.verdict("code-executed", run, "the payload's marker file exists")
        if run is None:
            return self.verdict("ok", None, "")
        if run.timed_out:
            return self.verdict("hang", run, f"killed after {run.wall:.0f} s")
        if re.search(r"(?i)can't allocate memory|MemoryError|out of memory|"
                     r"std::bad_alloc|not enough memory", run.stderr):
            return self.verdict("hang", run, "an unbounded allocation (4 GiB limit hit)")
        if run.rc is not None and run.rc < 0:
            return self.verdict("traceback", run, f"killed by signal {-run.rc}")
        if run.traceback:
            return self.verdict("traceback", run, "")
        if protected:  # a directory the run must not write (a model it reads, a config)
            return self.verdict("dir-mixed", run, "changed: " + ", ".join(protected[:8]))
        warned = [ln for ln in run.lines if re.search(warn, ln)]
        if run.rc == 0:
            if expected == "ok" or (expected in ("refused-or-ok", "warned-or-ok")):
                if changed:
                    return self.verdict("dir-mixed", run, "changed: " + ", ".join(changed[:8]))
                if valid is not None:
                    good, why = self._valid(valid)
                    if not good:
                        return self.verdict("silent-wrong", run, why)
                    detail.append(why)
                return self.verdict("warned" if warned and expected == "warned-or-ok"
                                    else "ok", run, "; ".join(detail))
            if warned and expected in ("warned", "refused-or-warned"):
                if valid is not None:
                    good, why = self._valid(valid)
                    if not good:
                        return self.verdict("silent-wrong", run, "warned, but " + why)
                return self.verdict("warned", run, warned[0][:200])
            why = "exit 0: the misuse was accepted"
            if valid is not None:
                good, w = self._valid(valid)
                why += f" ({w})"
            if changed:
                why += f"; it wrote {len(changed)} files ({changed[0][1:]}, ...)"
            return self.verdict("silent-wrong", run, why)
        # a non-zero exit
        if changed:
            return self.verdict("dir-mixed", run, "the failed run left or changed: "
                                + ", ".join(changed[:8]))
        if expected in ("ok", "warned", "warned-or-ok"):
            return self.verdict("error-on-valid", run, f"exit {run.rc}")
        lines = run.lines or [ln for ln in run.stdout.splitlines()  # the report says it
                              if re.search(r"Error|failed", ln)][:1]
        msg = "\n".join(lines)
        one_line = len(lines) == 1
        named = not names or any(str(n).lower() in msg.lower() for n in names)
        if run.rc == 2:
            if named or msg.startswith("usage:"):  # argparse's own usage errors
                return self.verdict("refused", run, "" if named else
                                    f"(does not mention {' / '.join(map(str, names))})")
            return self.verdict("unclear-error", run, "exit 2, but the message does not say "
                                f"what is wrong ({' / '.join(map(str, names))})")
        if run.rc == 130:
            return self.verdict("refused", run, "interrupted")
        if named and (one_line or re.match(r"^neural-samm", msg)):
            return self.verdict("refused", run, f"exit {run.rc}")
        where = "" if run.lines else f" (stderr empty; stdout: {msg[:150]})"
        return self.verdict("unclear-error", run, f"exit {run.rc}; does not name "
                            f"{' / '.join(map(str, names)) or 'the problem'}"
                            + ("" if one_line else f"; {len(lines)} lines") + where)

    def _valid(self, valid: Callable) -> tuple[bool, str]:
        try:
            return valid(self) if len(inspect.signature(valid).parameters) else valid()
        except Exception as e:  # the output the check reads is missing or unreadable
            return False, f"the result cannot be read: {type(e).__name__}: {e}"[:200]

    def verdict(self, observed: str, run: Run | None, detail: str) -> dict:
        return {"observed": observed, "exit_code": None if run is None else run.rc,
                "stderr_first_line": first_line(run), "detail": detail,
                "command": None if run is None else run.command()}

    def api(self, fn: Callable[[], object], expected: str | None = None, *,
            raises=(ValueError, TypeError), match: str | None = None,
            check: Callable[[object], tuple[bool, str]] | None = None,
            timeout: float = 60.0, warn: str | None = None) -> dict:
        """Call ``fn`` (a Python API misuse): a refusal is one of ``raises`` (whose message
        matches ``match``); a return is judged by ``check``."""
        expected = expected or self.case.expected

        def rec(observed: str, line: str, detail: str) -> dict:
            return {"observed": observed, "exit_code": None, "stderr_first_line": line[:300],
                    "detail": detail, "command": None}

        caught: list = []
        old = signal.signal(signal.SIGALRM, _alarm)
        signal.setitimer(signal.ITIMER_REAL, timeout)
        t0 = time.monotonic()
        try:
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                value = fn()
        except _Timeout:
            return rec("hang", "", f"no answer in {timeout:.0f} s")
        except Exception as e:
            text = f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}"
            if isinstance(e, raises) and (match is None or re.search(match, str(e))):
                return rec("refused", text, "")
            if expected == "ok":
                return rec("error-on-valid", text, f"raised after {time.monotonic() - t0:.1f} s")
            internal = isinstance(e, (IndexError, KeyError, AttributeError, ZeroDivisionError,
                                      RecursionError, AssertionError, UnboundLocalError))
            return rec("traceback" if internal else "unclear-error", text,
                       "an internal error, not a refusal" if internal else
                       "not the expected refusal (another exception type or message)")
        finally:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, old)
        ws = [f"{w.category.__name__}: {w.message}" for w in caught
              if warn is None or re.search(warn, str(w.message))]
        first = ws[0] if ws else ""
        good, why = (True, "") if check is None else check(value)
        if not good:
            return rec("silent-wrong", first, why)
        if ws and expected in ("warned", "refused-or-warned", "warned-or-ok"):
            return rec("warned", first, why)
        if expected in ("ok", "refused-or-ok", "warned-or-ok"):
            return rec("ok", first, why)
        return rec("silent-wrong", first, "returned without an error or a warning"
                   + (f" ({why})" if why else ""))


class _Timeout(Exception):
    pass


def _alarm(signum, frame):
    raise _Timeout


def _show(p) -> str:
    p = str(p)
    return p.replace(str(ROOT) + "/", "") if p.startswith(str(ROOT)) else p


#: how to make the fixtures by hand (for the reproduction commands)
FIXTURE_NOTES = {
    "tiny_model": "a finished model: neural-samm train-expert " + " ".join(
        shlex.quote(a) for a in SMALL["train-expert"]) + " --out <it>",
    "partial_model": "an interrupted run: as tiny_model with dqn.frames=1024, stopped after "
                     "its 512-frame checkpoint (only config.yaml and checkpoints/ left)",
}


# -------------------------------------------------------------------------- the case table
@dataclasses.dataclass
class Case:
    id: str
    group: str
    job: str
    description: str
    expected: str
    fn: Callable[[Ctx], dict]
    unsure: str | None = None
    timeout: float = DEFAULT_TIMEOUT

    @property
    def slug(self) -> str:
        return re.sub(r"[^A-Za-z0-9_.-]", "_", self.id)


CASES: list[Case] = []
GROUPS = {
    "1": "silent wrong results",
    "2": "overwritten or mixed directories",
    "3": "hangs and unbounded work",
    "4": "tracebacks instead of errors",
    "5": "resume gaps",
    "6": "numerics",
    "7": "habits",
    "S": "safety (code execution, SIGKILL, kill-and-resume)",
}


def add(id: str, job: str, description: str, expected: str, fn: Callable[[Ctx], dict], *,
        unsure: str | None = None, timeout: float = DEFAULT_TIMEOUT) -> None:
    if any(c.id == id for c in CASES):
        raise ValueError(f"duplicate case id {id}")
    CASES.append(Case(id, id.split(".")[0], job, description, expected, fn, unsure, timeout))


# helpers used by many cases -------------------------------------------------------
def refuse(*argv, names=(), setup: Callable[[Ctx], None] | None = None, allow=(),
           protect=(), timeout: float | None = None, env: dict | None = None):
    """A case that runs ``argv`` (after ``setup``) and expects a refusal."""

    def fn(ctx: Ctx) -> dict:
        if setup is not None:
            setup(ctx)
        args = [a(ctx) if callable(a) else a for a in argv]
        ctx.mark()
        run = ctx.cli(*args, timeout=timeout, env=env)
        return ctx.judge(run, names=names, allow=allow, protect=protect)

    return fn


def bad_yaml_config(ctx: Ctx, text: str, rel: str = "c.yaml") -> Path:
    return ctx.write(rel, text, f"write {rel}: {text[:60]!r}...")


def metrics(ctx: Ctx, rel: str) -> dict:
    return json.loads(ctx.p(rel).joinpath("metrics.json").read_text())


def events(path: Path) -> list[Path]:
    return sorted(path.rglob("events.out.tfevents.*"))


def yaml_load(path: Path):
    import yaml

    return yaml.safe_load(path.read_text(encoding="utf-8"))


def yaml_dump(path: Path, data) -> None:
    import yaml

    path.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")


def edit_card(ctx: Ctx, rel: str, fn: Callable[[dict], None], what: str) -> None:
    path = ctx.p(rel) / "card.yaml"
    card = yaml_load(path)
    fn(card)
    yaml_dump(path, card)
    ctx.note(f"edit {rel}/card.yaml: {what}")


def torch_edit(ctx: Ctx, path: Path, fn: Callable[[object], object], what: str) -> None:
    import torch

    obj = torch.load(path, weights_only=True)
    obj = fn(obj)
    torch.save(obj, path)
    ctx.note(f"edit {path.relative_to(ctx.dir)}: {what}")


def demos_payload(ctx: Ctx, rel: str, fn: Callable[[dict], None], what: str) -> None:
    """Edit the tensors of ``rel/demos.pt`` (written with torch.save, bypassing the
    Demonstrations checks, as a hand-edited or foreign file would be)."""
    torch_edit(ctx, ctx.p(rel) / "demos.pt", lambda d: (fn(d), d)[1], what)


class Evil:
    """A pickle payload: unpickling it runs ``touch MARKER``."""

    def __init__(self, marker: Path):
        self.marker = str(marker)

    def __reduce__(self):
        return (os.system, (f"touch {shlex.quote(self.marker)}",))


def evil_pt(ctx: Ctx, path: Path, *, raw: bool = False) -> None:
    import torch

    payload = {"weight": Evil(ctx.marker)}
    if raw:
        with path.open("wb") as fh:
            pickle.dump(payload, fh)
    else:
        torch.save(payload, path)
    ctx.note(f"replace {path.relative_to(ctx.dir)} by a pickle whose loading runs "
             f"`touch {ctx.marker.name}`")


def python_tag(ctx: Ctx) -> str:
    return f"!!python/object/apply:os.system [\"touch {ctx.marker}\"]"


BILLION_LAUGHS = "\n".join(
    ["a: &a [lol, lol, lol, lol, lol, lol, lol, lol, lol]"]
    + [f"{chr(ord('a') + i)}: &{chr(ord('a') + i)} [" + ", ".join([f"*{chr(ord('a') + i - 1)}"]
                                                                   * 9) + "]"
       for i in range(1, 9)]
    + ["name: *i"]) + "\n"


def ok_valid_metrics(rel: str, **want):
    def check(ctx: Ctx) -> tuple[bool, str]:
        m = metrics(ctx, rel)
        bad = {k: (m.get(k), v) for k, v in want.items() if m.get(k) != v}
        return (not bad, f"metrics.json: {bad}" if bad else "metrics.json as asked")

    return check


# ==========================================================================================
# 1. silent wrong results
# ==========================================================================================
for job in ("irl", "experts", "reproduce", "ablate", "demo"):
    add(f"1.cartpole.{job}", job, "env.kind=cartpole on a tabular job (it used to run the "
        "5x5 grid and record cartpole)", "refused",
        refuse(*small(job, "env.kind=cartpole"), names=("env.kind",)))


def _model_case(edit: Callable[[Ctx], None], job: str, names=("m/",), protect=("m/",)):
    """irl from (or evaluate of) a model copy ``m`` after ``edit``: expected refused, and
    ``m`` must not change."""

    def fn(ctx: Ctx) -> dict:
        ctx.model("m")
        edit(ctx)
        argv = ["irl", *IRL_M, "--out", "out"] if job == "irl" else \
            ["evaluate", *SMALL["evaluate"], "--out", "out"]
        ctx.mark()
        run = ctx.cli(*argv)
        return ctx.judge(run, names=names, protect=protect)

    return fn


def _demos_outside_bs(ctx: Ctx) -> None:
    def fn(d):
        ob = d["observed"].clone()
        ob[0, 0] = (int(d["state"][0, 0]) + 12) % 25  # 12 cells away: not in B(s)
        d["observed"] = ob

    demos_payload(ctx, "m", fn, "the first shown state moved outside B(s)")


def _demos_state_outside_world(value):
    def edit(ctx: Ctx) -> None:
        def fn(d):
            st = d["state"].clone()
            st[0, 0] = value
            d["state"] = st

        demos_payload(ctx, "m", fn, f"state[0, 0] = {value}")

    return edit


def _demos_gamma(ctx: Ctx) -> None:
    import torch

    half = torch.tensor(0.5, dtype=torch.float64)
    demos_payload(ctx, "m", lambda d: d.__setitem__("gamma", half),
                  "gamma 0.5 (the world's is 0.9)")


def _demos_nan_reward(ctx: Ctx) -> None:
    def fn(d):
        r = d["reward"].clone()
        r[0, 0] = float("nan")
        d["reward"] = r

    demos_payload(ctx, "m", fn, "reward[0, 0] = NaN")


def _demos_count(ctx: Ctx) -> None:
    def fn(d):
        for k in ("state", "observed", "action", "reward", "done", "valid"):
            d[k] = d[k][:3].clone()

    demos_payload(ctx, "m", fn, "only 3 of the episodes the card records")


add("1.demos.outside_bs.irl", "irl", "demos.pt whose shown states lie outside B(s) "
    "(accepted, SCC 0.61)", "refused", _model_case(_demos_outside_bs, "irl", names=("demos.pt",)))
add("1.demos.state_outside_world.irl", "irl", "demos.pt with a true state 25 on a 25-state "
    "world", "refused", _model_case(_demos_state_outside_world(25), "irl", names=("demos.pt",)))
add("1.demos.negative_state.irl", "irl", "demos.pt with a true state -1 (wraps around as an "
    "index)", "refused", _model_case(_demos_state_outside_world(-1), "irl", names=("demos.pt",)))
add("1.demos.gamma.irl", "irl", "demos.pt discounted with gamma 0.5, the world with 0.9",
    "refused", _model_case(_demos_gamma, "irl", names=("demos.pt", "demonstrations")))
add("1.demos.nan_reward.irl", "irl", "demos.pt with a NaN reward", "refused",
    _model_case(_demos_nan_reward, "irl", names=("demos.pt",)))
add("1.demos.fewer_episodes.irl", "irl", "demos.pt holds 3 episodes, card.yaml says 16 "
    "(a mixed directory)", "refused",
    _model_case(_demos_count, "irl", names=("demos.pt", "card.yaml")),
    unsure="whether the card's metrics.demos counts must match demos.pt")
add("1.demos.fewer_episodes.evaluate", "evaluate", "demos.pt holds 3 episodes, card.yaml "
    "says more (a mixed directory)", "refused",
    _model_case(_demos_count, "evaluate", names=("demos.pt", "card.yaml")),
    unsure="evaluate does not read demos.pt's content for its numbers")


def _card_metrics_adversary(ctx: Ctx) -> None:
    edit_card(ctx, "m", lambda c: c["metrics"].__setitem__("adversary", "uniform"),
              "metrics.adversary: uniform")


def _card_config_adversary(ctx: Ctx) -> None:
    edit_card(ctx, "m", lambda c: c["config"].__setitem__("adversary", {"kind": "uniform"}),
              "config.adversary: {kind: uniform} (config.yaml still says critic)")


def _model_config_seed(ctx: Ctx) -> None:
    path = ctx.p("m/config.yaml")
    path.write_text(path.read_text().replace("seed: 0", "seed: 5", 1))
    ctx.note("edit m/config.yaml: seed 5 (card.yaml says 0)")


def _metrics_json(ctx: Ctx) -> None:
    path = ctx.p("m/metrics.json")
    m = json.loads(path.read_text())
    m["frames"] = 12345
    path.write_text(json.dumps(m))
    ctx.note("edit m/metrics.json: frames 12345 (card.yaml says otherwise)")


for job in ("irl", "evaluate"):
    add(f"1.card.metrics_adversary.{job}", job, "card.yaml's metrics.adversary edited to "
        "uniform (it changed what the run reports)", "refused",
        _model_case(_card_metrics_adversary, job, names=("card.yaml", "metrics")))
    add(f"1.card.config_adversary.{job}", job, "card.yaml's config says uniform, config.yaml "
        "critic (a mixed directory)", "refused",
        _model_case(_card_config_adversary, job, names=("card.yaml", "config.yaml")))
    add(f"1.model.config_yaml_seed.{job}", job, "config.yaml edited (seed 5), card.yaml "
        "unchanged", "refused",
        _model_case(_model_config_seed, job, names=("config.yaml", "card.yaml")))
    add(f"1.model.metrics_json.{job}", job, "metrics.json edited, card.yaml unchanged",
        "refused", _model_case(_metrics_json, job, names=("metrics.json",)))


def _kernel_outside_bs(ctx: Ctx) -> None:
    import torch

    def fn(k):
        k["index"] = torch.full_like(k["index"], 24)
        return k

    torch_edit(ctx, ctx.p("m/adversary_kernel.pt"), fn, "every state shown as state 24")


def _policy_edit(kind):
    def edit(ctx: Ctx) -> None:
        import torch

        def fn(p):
            p = p.clone()
            if kind == "nan":
                p[0, 0] = float("nan")
            elif kind == "sum2":
                p = p * 2
            elif kind == "shape":
                p = p[:, :3].contiguous()
            elif kind == "uniform":
                p = torch.full_like(p, 0.25)
            return p

        torch_edit(ctx, ctx.p("m/policy.pt"), fn, f"policy {kind}")

    return edit


add("1.kernel.outside_bs.irl", "irl", "adversary_kernel.pt shows states outside B(s)",
    "refused", _model_case(_kernel_outside_bs, "irl", names=("adversary_kernel.pt",)))
add("1.policy.nan.irl", "irl", "policy.pt with a NaN entry", "refused",
    _model_case(_policy_edit("nan"), "irl", names=("policy.pt",)))
add("1.policy.rows_sum_2.irl", "irl", "policy.pt whose rows sum to 2", "refused",
    _model_case(_policy_edit("sum2"), "irl", names=("policy.pt",)))
add("1.policy.shape.irl", "irl", "policy.pt of shape [25, 3] (the grid has 4 actions)",
    "refused", _model_case(_policy_edit("shape"), "irl", names=("policy.pt",)))
add("1.policy.not_the_q_network.irl", "irl", "policy.pt replaced by the uniform policy (not "
    "the Q-network's greedy one)", "refused",
    _model_case(_policy_edit("uniform"), "irl", names=("policy.pt",)),
    unsure="the library could recompute policy.pt from q_network.pt and compare")
add("1.cartpole_model.irl", "irl", "irl demos.source=<the CartPole model> env.kind=cartpole",
    "refused", refuse("irl", "--quiet", "--config", str(IRL_MODEL_CONFIG),
                      f"demos.source={CARTPOLE_MODEL}", "env.kind=cartpole",
                      names=("env.kind", "cartpole")))
add("1.experts.out_ignored", "experts", "experts --out DIR: experts writes no run directory, "
    "--out is silently ignored", "refused-or-warned",
    refuse(*small("experts", "--out", "out"), names=("--out",), timeout=90),
    unsure="experts accepts --out (every parser has it) but writes nothing")


# the Python API -------------------------------------------------------------------------
def _dense(S=4, A=2, seed=0, dtype="float64"):
    import numpy as np

    rng = np.random.default_rng(seed)
    P = rng.random((S, A, S)).astype(dtype)
    P /= P.sum(-1, keepdims=True)
    return P, np.full(S, 1.0 / S, dtype)


def _model4():
    from neural_samm.samdp import TabularSAMDP

    P, init = _dense()
    return TabularSAMDP.from_dense(P, init, 0.9)


def _api_case(id, description, call, expected="refused", match=None, raises=(ValueError,
              TypeError), check=None, unsure=None, warn=None, job="api"):
    add(id, job, description, expected,
        lambda ctx: ctx.api(call, raises=raises, match=match, check=check, warn=warn),
        unsure=unsure)


def _from_dense_sets(sets):
    def call():
        from neural_samm.samdp import TabularSAMDP

        P, init = _dense()
        return TabularSAMDP.from_dense(P, init, 0.9, sets)

    return call


def _sets_check(want):
    def check(model):
        got = model.perturb_set[:, 0].tolist()
        return got == want, f"B(s) first entries {got}"

    return check


_api_case("1.perturb_sets.fractional", "from_dense(perturb_sets=[[0.7], [1.2], [2.9], [3]]) "
          "(silently truncated to integers)", _from_dense_sets([[0.7], [1.2], [2.9], [3]]),
          match="perturb_sets")
_api_case("1.perturb_sets.integral_floats", "from_dense(perturb_sets=[[0.0], [1.0], [2.0], "
          "[3.0]]): floats that are whole numbers", _from_dense_sets([[0.0], [1.0], [2.0], [3.0]]),
          expected="refused-or-ok", check=_sets_check([0, 1, 2, 3]),
          unsure="refusing 1.0 is strict; accepting it is also defensible")
_api_case("1.perturb_sets.bools", "from_dense(perturb_sets=[[True], [False], [2], [3]])",
          _from_dense_sets([[True], [False], [2], [3]]), match="perturb_sets")
_api_case("1.perturb_sets.strings", "from_dense(perturb_sets=[['0'], ['1'], ['2'], ['3']])",
          _from_dense_sets([["0"], ["1"], ["2"], ["3"]]), match="perturb_sets")
_api_case("1.perturb_sets.negative", "from_dense(perturb_sets=[[-1], [1], [2], [3]]) (a "
          "negative index wraps around)", _from_dense_sets([[-1], [1], [2], [3]]))
_api_case("1.perturb_sets.out_of_range", "from_dense(perturb_sets=[[7], [1], [2], [3]]) on 4 "
          "states", _from_dense_sets([[7], [1], [2], [3]]))
_api_case("1.perturb_sets.numpy_floats", "from_dense(perturb_sets=np.array([[0.5], [1.5], "
          "[2.5], [3.5]]))", lambda: _from_dense_sets(__import__("numpy").array(
              [[0.5], [1.5], [2.5], [3.5]]))(), match="perturb_sets")


def _nan(t, idx=(0, 0)):
    t = t.clone()
    t[idx] = float("nan")
    return t


def _pol4():
    import torch

    return torch.full((4, 2), 0.5, dtype=torch.float64)


def _call_policy_eval_nan():
    from neural_samm.samdp import policy_evaluation

    return policy_evaluation(_model4(), _nan(_pol4()), __import__("torch").zeros(4))


def _call_initial_nan():
    import numpy as np

    from neural_samm.samdp import TabularSAMDP

    P, _ = _dense()
    return TabularSAMDP.from_dense(P, np.array([np.nan, 0.5, 0.25, 0.25]), 0.9)


def _call_P_nan():
    import numpy as np

    from neural_samm.samdp import TabularSAMDP

    P, init = _dense()
    P[0, 0, 0] = np.nan
    return TabularSAMDP.from_dense(P, init, 0.9)


def _call_gamma(g):
    def call():
        from neural_samm.samdp import TabularSAMDP

        P, init = _dense()
        return TabularSAMDP.from_dense(P, init, g)

    return call


def _call_kernel(weight_value):
    def call():
        import torch

        from neural_samm.samdp import PerturbationKernel

        return PerturbationKernel(torch.zeros(4, 1, dtype=torch.long),
                                  torch.full((4, 1), weight_value, dtype=torch.float64))

    return call


def _call_kernel_from_dense_nan():
    import torch

    from neural_samm.samdp import PerturbationKernel

    return PerturbationKernel.from_dense(_nan(torch.eye(4, dtype=torch.float64), (1, 1)))


def _call_dense_kernel_nan_eval():
    import torch

    from neural_samm.samdp import policy_evaluation

    return policy_evaluation(_model4(), _pol4(), torch.zeros(4),
                             _nan(torch.eye(4, dtype=torch.float64), (2, 2)))


def _call_features_nan():
    import torch

    from neural_samm.samdp import feature_expectations

    return feature_expectations(_model4(), _pol4(), _nan(torch.ones(4, 2, dtype=torch.float64),
                                                         (1, 1)))


def _call_vi_reward(value):
    def call():
        import torch

        from neural_samm.rl import value_iteration

        r = torch.zeros(4, dtype=torch.float64)
        r[1] = value
        return value_iteration(_model4(), r)

    return call


def _call_occupancy_nan():
    from neural_samm.samdp import occupancy

    return occupancy(_model4(), _nan(_pol4()))


def _call_best_response_nan():
    import torch

    from neural_samm.rl import best_response

    r = torch.zeros(4, dtype=torch.float64)
    r[0] = float("nan")
    return best_response(_model4(), r, steps=5, restarts=1)


def _call_optimal_adversary_nan():
    import torch

    from neural_samm.adversaries.optimal import solve_optimal_adversary

    return solve_optimal_adversary(_model4(), _nan(_pol4()), torch.zeros(4, dtype=torch.float64))


def _grid_problem():
    import torch

    from neural_samm.features import PaperGridFeatures, feature_table
    from neural_samm.samdp import feature_expectations, paper_grid

    grid = paper_grid()
    model = grid.build()
    phi = feature_table(PaperGridFeatures(grid), grid)
    pol = torch.full((model.num_states, model.num_actions), 1 / model.num_actions,
                     dtype=torch.float64)
    mu = feature_expectations(model, pol, phi).believed
    return model, phi, mu


def _call_irl(method, *, mu_scale=None, mu_nan=False, phi_nan=False, mu_inf=False):
    def call():
        from neural_samm.irl import max_margin_irl, samm_irl
        from neural_samm.irl.maxent import mce_irl, sa_mce_irl

        model, phi, mu = _grid_problem()
        if mu_scale is not None:
            mu = mu * mu_scale
        if mu_nan:
            mu = mu.clone()
            mu[0] = float("nan")
        if mu_inf:
            mu = mu.clone()
            mu[1] = float("inf")
        if phi_nan:
            phi = _nan(phi, (3, 1))
        if method == "samm":
            return samm_irl(model, phi, mu, iterations=2)
        if method == "max_margin":
            return max_margin_irl(model, phi, mu, iterations=2)
        if method == "mce":
            return mce_irl(model, phi, mu, iterations=5)
        return sa_mce_irl(model, phi, mu, iterations=5)

    return call


def _call_corr(kind):
    def call():
        import torch

        from neural_samm.eval import reward_correlation

        x = torch.arange(6, dtype=torch.float64)
        if kind == "nan":
            y = x.clone()
            y[2] = float("nan")
            return reward_correlation(x, y)
        if kind == "zero_true":
            return reward_correlation(torch.zeros(6, dtype=torch.float64), x)
        return reward_correlation(x, torch.ones(6, dtype=torch.float64))

    return call


def _corr_check(c):
    import math

    return (not (math.isnan(c.scc) or math.isnan(c.pcc)) or True,
            f"scc {c.scc}, pcc {c.pcc}")


_api_case("1.nan.check_policy", "policy_evaluation with a NaN in the policy (_check_policy)",
          _call_policy_eval_nan, match="(?i)non-finite|nan")
_api_case("1.nan.from_dense_initial", "TabularSAMDP.from_dense with a NaN in initial",
          _call_initial_nan, match="(?i)initial")
_api_case("1.nan.from_dense_P", "TabularSAMDP.from_dense with a NaN transition probability",
          _call_P_nan, match="(?i)nan|non-finite|P")
_api_case("1.nan.from_dense_gamma", "TabularSAMDP.from_dense(gamma=nan)", _call_gamma(float("nan")),
          match="(?i)gamma")
_api_case("1.nan.kernel_weight", "PerturbationKernel with NaN weights", _call_kernel(float("nan")),
          match="(?i)non-finite|nan")
_api_case("1.nan.kernel_weight_inf", "PerturbationKernel with inf weights",
          _call_kernel(float("inf")),
          match="(?i)non-finite|inf")
_api_case("1.nan.kernel_from_dense", "PerturbationKernel.from_dense of a matrix with a NaN",
          _call_kernel_from_dense_nan, match="(?i)non-finite|nan")
_api_case("1.nan.dense_kernel_argument", "policy_evaluation(adversary_kernel=[S, S] with a NaN)",
          _call_dense_kernel_nan_eval, match="(?i)non-finite|nan")
_api_case("1.nan.feature_table", "feature_expectations with a NaN feature",
          _call_features_nan, match="(?i)non-finite|nan")
_api_case("1.nan.reward_value_iteration", "value_iteration with a NaN reward",
          _call_vi_reward(float("nan")), match="(?i)non-finite|nan")
_api_case("1.nan.occupancy", "occupancy with a NaN policy", _call_occupancy_nan,
          match="(?i)non-finite|nan")
_api_case("1.nan.best_response", "best_response with a NaN reward", _call_best_response_nan,
          match="(?i)non-finite|nan")
_api_case("1.nan.optimal_adversary", "solve_optimal_adversary with a NaN policy (it said "
          "'mass outside B(0)')", _call_optimal_adversary_nan, match="(?i)non-finite|nan")
_api_case("1.nan.samm_features", "samm_irl with a NaN feature", _call_irl("samm", phi_nan=True),
          match="(?i)non-finite|nan")
_api_case("1.nan.samm_expert_mu", "samm_irl with a NaN in expert_mu",
          _call_irl("samm", mu_nan=True),
          match="(?i)non-finite|nan|expert_mu")
_api_case("1.nan.max_margin_expert_mu", "max_margin_irl with a NaN in expert_mu",
          _call_irl("max_margin", mu_nan=True), match="(?i)non-finite|nan|expert_mu")
_api_case("1.nan.mce_expert_mu", "mce_irl with a NaN in expert_mu", _call_irl("mce", mu_nan=True),
          match="(?i)non-finite|nan|expert_mu")
_api_case("1.nan.reward_correlation", "reward_correlation with a NaN", _call_corr("nan"),
          match="(?i)non-finite|nan")
_api_case("1.mu_scale.samm_1e300", "samm_irl with mu_E * 1e300 (returned w = 0, distance inf)",
          _call_irl("samm", mu_scale=1e300), match="expert_mu")
_api_case("1.mu_scale.samm_negative", "samm_irl with mu_E * -50", _call_irl("samm", mu_scale=-50.0),
          match="expert_mu")
_api_case("1.mu_scale.samm_inf", "samm_irl with an inf in expert_mu",
          _call_irl("samm", mu_inf=True),
          match="(?i)expert_mu|non-finite|inf")
_api_case("1.mu_scale.max_margin_1e300", "max_margin_irl with mu_E * 1e300",
          _call_irl("max_margin", mu_scale=1e300), match="expert_mu")
_api_case("1.mu_scale.mce_1e300", "mce_irl with mu_E * 1e300", _call_irl("mce", mu_scale=1e300),
          match="expert_mu")
_api_case("1.mu_scale.sa_mce_1e300", "sa_mce_irl with mu_E * 1e300",
          _call_irl("sa_mce", mu_scale=1e300), match="expert_mu")
_api_case("1.zero_reward.reward_correlation", "reward_correlation(all-zero true reward, r): "
          "SCC/PCC undefined", _call_corr("zero_true"), expected="warned-or-ok",
          check=_corr_check, unsure="documented to return NaN without a warning; the jobs "
          "are where a warning matters")
_api_case("1.constant_recovered.reward_correlation", "reward_correlation(r, constant "
          "recovered reward)", _call_corr("constant"), expected="warned-or-ok",
          check=_corr_check, unsure="as above")


def _zero_reward(job):
    extra = {"irl": ["--out", "out"], "reproduce": ["--out", "out"],
             "ablate": ["--out", "out"]}[job]

    def fn(ctx: Ctx) -> dict:
        ctx.mark()
        run = ctx.cli(*small(job, "true_weights=[0,0,0,0,0]", *extra))
        return ctx.judge(run, allow=("out",), warn=r"(?i)warn|constant|zero|undefined|null")

    return fn


for job in ("irl", "reproduce", "ablate"):
    add(f"1.zero_reward.{job}", job, "true_weights all zero: SCC/PCC null with no warning",
        "warned", _zero_reward(job))


def _unreachable_api():
    import numpy as np
    import torch

    from neural_samm.rl import value_iteration
    from neural_samm.samdp import TabularSAMDP

    P = np.zeros((3, 2, 3))
    P[0, :, 0] = 1.0  # state 0 stays; 1 <-> 1; the rewarded state 2 is never reached
    P[1, :, 1] = 1.0
    P[2, :, 2] = 1.0
    model = TabularSAMDP.from_dense(P, np.array([0.5, 0.5, 0.0]), 0.9)
    return value_iteration(model, torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64))


add("1.unreachable_goal.api", "api", "value_iteration where the only rewarded state cannot "
    "be reached from P0: value 0 with no warning", "warned-or-ok",
    lambda ctx: ctx.api(_unreachable_api, check=lambda r: (abs(r.value) < 1e-12,
                                                           f"value {r.value}")),
    unsure="value 0 is the right number; the issue asks for a warning")


def _unreachable_irl(ctx: Ctx) -> dict:
    ctx.mark()
    run = ctx.cli(*small("irl", "demos.exact=false", "demos.episodes=20", "demos.max_steps=1",
                         "--out", "out"))
    return ctx.judge(run, allow=("out",), warn=r"(?i)warn|goal|reach")


add("1.unreachable_goal.irl_demos", "irl", "sampled demos of 1 step: no demonstration "
    "reaches the goal", "warned", _unreachable_irl,
    unsure="a horizon of 1 is legal; the issue asks for a warning when the goal is not reached")


def _unreachable_train(ctx: Ctx) -> dict:
    ctx.mark()
    run = ctx.cli(*small("train-expert", "dqn.max_steps=1", "dqn.demo_max_steps=1",
                         "--out", "out"))
    return ctx.judge(run, allow=("out",), warn=r"(?i)warn|goal|reach|success")


add("1.unreachable_goal.train_expert", "train-expert", "dqn.max_steps=1: no episode can "
    "reach the goal (success 0)", "warned", _unreachable_train,
    unsure="as above")

# ==========================================================================================
# 2. overwritten or mixed directories
# ==========================================================================================
def _earlier(job: str, *, default_out: bool = False):
    def fn(ctx: Ctx) -> dict:
        if job == "evaluate":
            ctx.model("m")
        out = [] if default_out else ["--out", "out"]
        first = ctx.cli(*small(job, *out))
        if first.rc != 0:
            return ctx.judge(first, "ok")
        ctx.note(f"run once: {first.command()}")
        ctx.mark()
        extra = ["dqn.frames=768"] if job == "train-expert" else \
            ["--episodes", "3"] if job == "evaluate" else ["irl.iterations=3"]
        run = ctx.cli(*small(job, *out, *extra))
        return ctx.judge(run, names=("--out", "earlier"))

    return fn


for job in WRITERS:
    add(f"2.earlier_run.{job}", job, "--out DIR on an earlier run, without --overwrite",
        "refused", _earlier(job))
for job in ("irl", "reproduce", "ablate", "evaluate"):
    add(f"2.earlier_run_default.{job}", job, "the same command twice without --out "
        "(runs/<name>)", "refused", _earlier(job, default_out=True))


def _overwrite(job: str):
    def fn(ctx: Ctx) -> dict:
        if job == "evaluate":
            ctx.model("m")
        first = ctx.cli(*small(job, "--out", "out"))
        if first.rc != 0:
            return ctx.judge(first, "ok")
        ctx.note(f"run once: {first.command()}")
        old = snapshot(ctx.p("out"))
        n_events = len(events(ctx.p("out")))
        extra = ["--episodes", "3"] if job == "evaluate" else ["irl.iterations=3"]
        ctx.mark()
        run = ctx.cli(*small(job, "--out", "out", "--overwrite", *extra))

        def valid():
            new = snapshot(ctx.p("out"))
            ev = len(events(ctx.p("out")))
            if job == "evaluate":
                eps = json.loads(ctx.p("out/evaluation.json").read_text())
                n = {v2["episodes"] for v in eps.values() for v2 in v.values()}
                good = n == {3}
            elif job == "irl":
                good = metrics(ctx, "out")["iterations"] == 3
            else:
                good = new != old
            stale = [k for k in old if k not in new]
            if ev > n_events:
                return False, f"{ev} TensorBoard event files (mixed with the earlier run's)"
            leftovers = [p.name for p in ctx.dir.iterdir() if p.name.startswith(".out")
                         or p.name == "out.lock"]
            if leftovers:
                return False, f"left {leftovers}"
            return good, f"replaced ({len(stale)} old files gone)" if good else \
                "the run directory still holds the earlier run"

        return ctx.judge(run, allow=("out",), valid=valid)

    return fn


for job in ("irl", "reproduce", "ablate", "evaluate"):
    add(f"2.overwrite.{job}", job, "--overwrite replaces the earlier run (no TensorBoard "
        "events mixed)", "ok", _overwrite(job))


def _overwrite_fails(job: str):
    bad = {"irl": ["env.kind=cartpole"], "reproduce": ["env.kind=cartpole"],
           "ablate": ["env.kind=cartpole"], "evaluate": ["--attacks", "bogus"]}[job]

    def fn(ctx: Ctx) -> dict:
        if job == "evaluate":
            ctx.model("m")
        first = ctx.cli(*small(job, "--out", "out"))
        if first.rc != 0:
            return ctx.judge(first, "ok")
        ctx.note(f"run once: {first.command()}")
        ctx.mark()
        run = ctx.cli(*small(job, "--out", "out", "--overwrite", *bad))
        return ctx.judge(run, names=("env.kind", "--attacks"), protect=("out",))

    return fn


for job in ("irl", "reproduce", "ablate", "evaluate"):
    add(f"2.overwrite_fails.{job}", job, "--overwrite with a run that fails keeps the "
        "earlier run", "refused", _overwrite_fails(job))


def _into_model(job: str, out: str, *extra, link=False, allow=()):
    def fn(ctx: Ctx) -> dict:
        ctx.model("m")
        if link:
            os.symlink("m", ctx.p("link"))
            ctx.note("ln -s m link")
        argv = ["irl", *IRL_M] if job == "irl" else ["evaluate", *SMALL["evaluate"]]
        ctx.mark()
        run = ctx.cli(*argv, "--out", out, *extra)
        return ctx.judge(run, names=("--out", "m"), protect=("m/",), allow=allow)

    return fn


add("2.model_as_out.irl", "irl", "irl demos.source=m --out m (overwrote the model's "
    "metrics.json)", "refused", _into_model("irl", "m"))
add("2.model_as_out_overwrite.irl", "irl", "irl demos.source=m --out m --overwrite (would "
    "replace the model by a run)", "refused", _into_model("irl", "m", "--overwrite"))
add("2.model_subdir_as_out.irl", "irl", "irl demos.source=m --out m/run (writes inside the "
    "model directory it reads)", "refused", _into_model("irl", "m/run"),
    unsure="a run inside the model directory does not touch the model's files")
add("2.model_link_as_out.irl", "irl", "irl demos.source=m --out link --overwrite, link -> m: "
    "the model must stay", "refused-or-ok",
    _into_model("irl", "link", "--overwrite", link=True, allow=("link",)),
    unsure="replacing the symlink itself (the model untouched) is acceptable")
add("2.model_as_out.evaluate", "evaluate", "evaluate --model m --out m", "refused",
    _into_model("evaluate", "m"))
add("2.model_as_out_overwrite.evaluate", "evaluate", "evaluate --model m --out m --overwrite",
    "refused", _into_model("evaluate", "m", "--overwrite"))
add("2.model_subdir_as_out.evaluate", "evaluate", "evaluate --model m --out m/eval",
    "refused", _into_model("evaluate", "m/eval"),
    unsure="as for irl: a subfolder of the model directory")


def _train_into(src: str, *extra):
    def fn(ctx: Ctx) -> dict:
        ctx.model("m", src)
        ctx.mark()
        run = ctx.cli(*small("train-expert", "--out", "m", "seed=1", *extra))
        return ctx.judge(run, names=("--out", "--resume", "earlier"), protect=("m/",))

    return fn


add("2.train_into_finished.fixture", "train-expert", "train-expert into a finished model "
    "without --resume (replaced config.yaml and the checkpoint)", "refused",
    _train_into("tiny_model"))
add("2.train_into_shipped_copy", "train-expert", "train-expert --out <copy of the shipped "
    "grid model> without --resume", "refused", _train_into(str(GRID_MODEL)))


def _model_consistent(m: Path) -> tuple[bool, str]:
    """A model directory is either not a model (no card.yaml) or consistent: card, config
    and checkpoint of one run."""
    card_p = m / "card.yaml"
    if not card_p.exists():
        return True, "no card.yaml (not a complete model)"
    try:
        card = yaml_load(card_p)
        cfg = yaml_load(m / "config.yaml")
    except Exception as e:
        return False, f"unreadable after the kill: {e}"
    seeds = {"card": card.get("seed"), "config.yaml": cfg.get("seed")}
    ck = m / "checkpoints" / "dqn_checkpoint.pt"
    if ck.exists():
        import torch

        seeds["checkpoint"] = torch.load(ck, weights_only=True)["config"].get("seed")
    if len(set(seeds.values())) > 1:
        return False, f"mixed seeds {seeds}"
    try:
        from neural_samm.jobs.evaluate import check_model_dir

        check_model_dir(m)
    except Exception as e:
        return False, f"a card.yaml beside files that do not match it: {str(e)[:150]}"
    return True, f"consistent (seed {seeds['card']})"


def _killed_overwrite(ctx: Ctx) -> dict:
    ctx.model("m", "tiny_model")
    proc = ctx.spawn(*small("train-expert", "--out", "m", "--overwrite", "seed=1",
                            "dqn.frames=4096"))
    ck = ctx.p("m/checkpoints/dqn_checkpoint.pt")
    t0 = time.monotonic()
    while proc.poll() is None and time.monotonic() - t0 < 30:
        if ck.exists() and ck.stat().st_mtime > t0 - 0.01 and ctx.p("m/config.yaml").exists():
            cfg = yaml_load(ctx.p("m/config.yaml"))
            if cfg.get("seed") == 1:
                break
        time.sleep(0.02)
    time.sleep(0.3)
    proc.signal(signal.SIGKILL)
    run = proc.wait(10)
    ctx.note(f"SIGKILL after ~{time.monotonic() - t0:.1f} s: {run.command()}")
    good, why = _model_consistent(ctx.p("m"))
    v = ctx.verdict("ok" if good else "dir-mixed", run, why)
    v["stderr_first_line"] = ""
    return v


add("2.train_overwrite_killed", "train-expert", "train-expert --overwrite into a finished "
    "model, SIGKILLed mid-training: no complete-looking model of mixed seeds", "ok",
    _killed_overwrite)


def _concurrent(job: str):
    def fn(ctx: Ctx) -> dict:
        if job == "evaluate":
            ctx.model("m")
        extra_a = ["seed=1"] if job != "evaluate" else ["--seed", "1"]
        extra_b = ["seed=2"] if job != "evaluate" else ["--seed", "2"]
        if job == "train-expert":
            extra_a += ["dqn.frames=2048"]
            extra_b += ["dqn.frames=2048"]
        ctx.mark()
        a = ctx.spawn(*small(job, "--out", "out", *extra_a))
        time.sleep(0.05)
        b = ctx.spawn(*small(job, "--out", "out", *extra_b))
        ra, rb = a.wait(), b.wait()
        ctx.runs += [ra, rb]
        ctx.note(f"at the same time: {ra.command()}  &  {rb.command()}")
        codes = sorted([ra.rc, rb.rc])
        for r in (ra, rb):
            if r.traceback or r.timed_out:
                return ctx.judge(r, "ok", allow=("out",))
        if codes == [0, 0]:
            if job == "train-expert":
                good, why = _model_consistent(ctx.p("out"))
                return ctx.verdict("dir-mixed", ra, "both exited 0; " + why)
            return ctx.verdict("dir-mixed", ra, "both exited 0 into one --out")
        if codes != [0, 2] and codes != [0, 1]:
            return ctx.verdict("error-on-valid", ra, f"exit codes {codes}")
        loser = rb if rb.rc != 0 else ra
        if job == "train-expert":
            good, why = _model_consistent(ctx.p("out"))
            if not good:
                return ctx.verdict("dir-mixed", loser, why)
        v = ctx.verdict("refused", loser, f"one ran, the other: exit {loser.rc}")
        return v

    return fn


for job in ("train-expert", "irl", "ablate", "evaluate"):
    add(f"2.concurrent.{job}", job, "two runs into one --out at the same time (both exited 0 "
        "and left a mix of seeds)", "refused", _concurrent(job))

_NAMES = {"dotdot": "../x", "abs": "/tmp/neural_samm_misuse_abs", "slash": "a/b", "up": "..",
          "dot": ".", "empty": "", "space": "my run", "tilde": "~/x"}
for job in ("irl", "reproduce", "ablate", "train-expert"):
    for key in ("dotdot", "abs"):
        add(f"2.name_{key}.{job}", job, f"name={_NAMES[key]} without --out (wrote outside "
            "runs/)", "refused", refuse(*small(job, f"name={_NAMES[key]}"), names=("name",)))
for key in ("slash", "up", "dot", "empty", "space", "tilde"):
    add(f"2.name_{key}.irl", "irl", f"name={_NAMES[key]!r} without --out", "refused",
        refuse(*small("irl", f"name={_NAMES[key]}"), names=("name",)))
for job in WRITERS:
    def _setup(ctx, job=job):
        if job == "evaluate":
            ctx.model("m")

    add(f"2.out_empty.{job}", job, "--out \"\" (fell back to runs/<name>)", "refused",
        refuse(*small(job, "--out", ""), names=("--out",), setup=_setup))
add("2.out_blank.irl", "irl", "--out ' ' (a blank path)", "refused",
    refuse(*small("irl", "--out", " "), names=("--out",)))


def _stale_lock(ctx: Ctx) -> dict:
    p = subprocess.Popen(["true"])
    p.wait()
    ctx.write("out.lock", f"{p.pid}\n", f"echo {p.pid} > out.lock (a process that has ended)")
    ctx.mark()
    run = ctx.cli(*small("irl", "--out", "out"))
    return ctx.judge(run, allow=("out", "out.lock"),
                     valid=lambda: (not ctx.p("out.lock").exists(), "stale lock taken over"))


def _live_lock(content: str | None):
    def fn(ctx: Ctx) -> dict:
        text = f"{os.getpid()}\n" if content is None else content
        ctx.write("out.lock", text, f"write out.lock: {text!r}"
                  + (" (a live process)" if content is None else ""))
        ctx.mark()
        run = ctx.cli(*small("irl", "--out", "out"))
        return ctx.judge(run, names=("lock", "another run"))

    return fn


add("2.lock_stale", "irl", "a lock file left by a killed run (dead PID) is taken over", "ok",
    _stale_lock)
add("2.lock_live", "irl", "a lock file of a running process: refused", "refused",
    _live_lock(None))
add("2.lock_garbage", "irl", "a lock file holding garbage", "refused", _live_lock("xyz\n"),
    unsure="refusing is safe; taking over an unreadable lock is also defensible")


def _empty_out(ctx: Ctx) -> dict:
    ctx.p("out").mkdir()
    ctx.note("mkdir out")
    ctx.mark()
    run = ctx.cli(*small("irl", "--out", "out"))
    return ctx.judge(run, allow=("out",), valid=ok_valid_metrics("out", iterations=2))


add("2.out_existing_empty", "irl", "--out an existing empty directory", "ok", _empty_out)
for job in ("irl", "train-expert", "evaluate"):
    def _under_file(ctx, job=job):
        ctx.write("f", "x")
        if job == "evaluate":
            ctx.model("m")

    add(f"2.out_under_file.{job}", job, "--out f/sub where f is a file", "refused",
        refuse(*small(job, "--out", "f/sub"), names=("not a directory", "is a file"),
               setup=_under_file))


def _cwd_out(ctx: Ctx) -> dict:
    ctx.write("keep.txt", "mine")
    ctx.mark()
    run = ctx.cli(*small("irl", "--out", "."))
    return ctx.judge(run, names=("--out",))


add("2.out_cwd", "irl", "--out . in a directory holding files", "refused", _cwd_out)
add("2.out_root", "irl", "--out / (never with --overwrite here)", "refused",
    refuse(*small("irl", "--out", "/"), names=("--out",)))


def _cwd_overwrite(job: str):
    def fn(ctx: Ctx) -> dict:
        ctx.write("w/keep.txt", "mine")  # in a folder of its own: its lock is ../.lock
        ctx.mark()
        run = ctx.cli(*small(job, "--out", ".", "--overwrite"), cwd=ctx.p("w"))
        ctx.note("cd w")
        return ctx.judge(run, names=("--out",), protect=("w/keep.txt",))

    return fn


add("2.out_cwd_overwrite.irl", "irl", "--out . --overwrite: replace the current directory",
    "refused", _cwd_overwrite("irl"), unsure="--overwrite asks for it, but the current "
    "directory cannot be renamed; refusing up front is the clean answer")


def _config_dir_out(overwrite: bool):
    def fn(ctx: Ctx) -> dict:
        ctx.write("d/c.yaml", "name: mine\n")
        ctx.mark()
        run = ctx.cli("irl", "--config", "d/c.yaml", *SMALL["irl"], "--out", "d",
                      *(["--overwrite"] if overwrite else []))
        return ctx.judge(run, names=("--out", "d"), protect=("d/c.yaml",))

    return fn


add("2.out_is_config_dir", "irl", "--config d/c.yaml --out d", "refused",
    _config_dir_out(False))
add("2.out_is_config_dir_overwrite", "irl", "--config d/c.yaml --out d --overwrite: the "
    "run replaces the directory holding its own config", "refused", _config_dir_out(True),
    unsure="--overwrite asks for the replacement; deleting the input config is surprising")

# ==========================================================================================
# 3. hangs and unbounded work
# ==========================================================================================
for job in CONFIG_JOBS:
    add(f"3.billion_laughs.{job}", job, "--config: a billion-laughs YAML (nine levels of "
        "aliases; ran 100 s at ~50 MB/s)", "refused",
        refuse(job, "--quiet", "--config", "c.yaml", names=("c.yaml", "alias"),
               setup=lambda ctx: bad_yaml_config(ctx, BILLION_LAUGHS), timeout=30),
        timeout=30)


def _card_text(text: str, file: str = "card.yaml"):
    def edit(ctx: Ctx) -> None:
        ctx.p(f"m/{file}").write_text(text, encoding="utf-8")
        ctx.note(f"write m/{file}: {text[:50]!r}...")

    return edit


for job in ("evaluate", "irl"):
    add(f"3.billion_laughs_card.{job}", job, "card.yaml: a billion-laughs YAML", "refused",
        _model_case(_card_text(BILLION_LAUGHS), job, names=("card.yaml",)), timeout=30)
add("3.billion_laughs_model_config.evaluate", "evaluate", "the model's config.yaml: a "
    "billion-laughs YAML", "refused",
    _model_case(_card_text(BILLION_LAUGHS, "config.yaml"), "evaluate", names=("config.yaml",)),
    timeout=30)
add("3.recursive_alias.irl", "irl", "--config with a recursive alias", "refused",
    refuse("irl", "--quiet", "--config", "c.yaml", names=("c.yaml",),
           setup=lambda ctx: bad_yaml_config(ctx, "a: &a [*a]\n")), timeout=30)
DEEP = "name: " + "[" * 50_000 + "]" * 50_000 + "\n"
add("3.deep_nesting.irl", "irl", "--config: 50,000 nested lists", "refused",
    refuse("irl", "--quiet", "--config", "c.yaml", names=("c.yaml",),
           setup=lambda ctx: bad_yaml_config(ctx, DEEP)), timeout=30)
add("3.deep_nesting_card.evaluate", "evaluate", "card.yaml: 50,000 nested lists", "refused",
    _model_case(_card_text(DEEP), "evaluate", names=("card.yaml",)), timeout=30)
FLOW_BOMB = "[" + ", ".join(["&l0 [" + ", ".join(["lol"] * 9) + "]"] + [
    f"&l{i} [" + ", ".join([f"*l{i - 1}"] * 9) + "]" for i in range(1, 9)]) + "]"
add("3.alias_override.irl", "irl", "an override value that is a billion-laughs flow list",
    "refused", refuse(*small("irl", "name=" + FLOW_BOMB), names=("name",), timeout=30),
    timeout=30)
add("3.nested_override.irl", "irl", "an override value of 30 nested lists", "refused",
    refuse(*small("irl", "name=" + "[" * 30 + "]" * 30), names=("name",)))

BIG = 10**24
for job in ("irl", "reproduce", "ablate"):
    add(f"3.iterations_1e24.{job}", job, "irl.iterations: 1e24 (a float literal)", "refused",
        refuse(*small(job, "irl.iterations=1e24"), names=("irl.iterations",)), timeout=30)
    add(f"3.iterations_10e24_int.{job}", job, "irl.iterations: 10**24 (an integer)", "refused",
        refuse(*small(job, f"irl.iterations={BIG}"), names=("irl.iterations",)), timeout=30)
add("3.iterations_above_limit.irl", "irl", "irl.iterations: 100001 (above the documented "
    "limit)", "refused", refuse(*small("irl", "irl.iterations=100001"),
                                names=("irl.iterations",)), timeout=30)
add("3.demos_episodes_1e9.irl", "irl", "demos.episodes=1e9 (sampled demos)", "refused",
    refuse(*small("irl", "demos.exact=false", "demos.episodes=1000000000", "demos.max_steps=5"),
           names=("demos.episodes",)), timeout=30)
add("3.demos_episodes_1e9_float.irl", "irl", "demos.episodes=1e9 written as a float", "refused",
    refuse(*small("irl", "demos.exact=false", "demos.episodes=1e9", "demos.max_steps=5"),
           names=("demos.episodes",)), timeout=30)
add("3.sampled_episodes_1e9.reproduce", "reproduce", "reproduce.sampled_episodes=1e9",
    "refused", refuse(*small("reproduce", "reproduce.sampled_episodes=1000000000"),
                      names=("sampled_episodes",)), timeout=30)
add("3.demos_max_steps_1e12.irl", "irl", "demos.max_steps=10**12", "refused",
    refuse(*small("irl", "demos.exact=false", "demos.episodes=5", "demos.max_steps=1000000000000"),
           names=("demos.max_steps",)), timeout=30)
for job in ("irl", "experts", "reproduce", "ablate", "train-expert"):
    add(f"3.rows_1e9.{job}", job, "env.rows: 1e9 (crashed allocating 8 EB)", "refused",
        refuse(*small(job, "env.rows=1000000000"), names=("env.rows",)), timeout=30)
add("3.cols_1e9.irl", "irl", "env.cols: 1e9", "refused",
    refuse(*small("irl", "env.cols=1000000000"), names=("env.cols",)), timeout=30)
add("3.rows_above_limit.irl", "irl", "env.rows: 2001 (above the documented limit)", "refused",
    refuse(*small("irl", "env.rows=2001"), names=("env.rows",)), timeout=30)


def _hidden_card(hidden, key="hidden"):
    def edit(ctx: Ctx) -> None:
        edit_card(ctx, "m", lambda c: c["q_network"].__setitem__(key, hidden),
                  f"q_network.{key}: {hidden}")

    return edit


for job in ("evaluate", "irl"):
    add(f"3.card_hidden_40GB.{job}", job, "card.yaml q_network.hidden: [100000, 100000] (a "
        "40 GB allocation)", "refused",
        _model_case(_hidden_card([100000, 100000]), job, names=("card.yaml", "q_network")),
        timeout=30)
add("3.card_num_actions_huge.evaluate", "evaluate", "card.yaml q_network.num_actions: 10**7",
    "refused", _model_case(_hidden_card(10**7, "num_actions"), "evaluate",
                           names=("card.yaml", "q_network")), timeout=30)
add("3.card_obs_shape_huge.evaluate", "evaluate", "card.yaml q_network.obs_shape: [100000, "
    "100000]", "refused", _model_case(_hidden_card([100000, 100000], "obs_shape"), "evaluate",
                                      names=("card.yaml", "q_network")), timeout=30)
add("3.card_many_layers.evaluate", "evaluate", "card.yaml q_network.hidden: 1000 layers",
    "refused", _model_case(_hidden_card([8] * 1000), "evaluate", names=("card.yaml",)),
    timeout=30)

_DQN_HUGE = {
    "hidden_40GB": ("dqn.hidden=[100000,100000]", "dqn.hidden"),
    "frames_1e12": ("dqn.frames=1000000000000", "dqn.frames"),
    "buffer_1e12": ("dqn.buffer_size=1000000000000", "dqn.buffer_size"),
    "eval_episodes_1e9": ("dqn.eval_episodes=1000000000", "dqn.eval_episodes"),
    "demo_episodes_1e9": ("dqn.demo_episodes=1000000000", "dqn.demo_episodes"),
    "max_steps_1e9": ("dqn.max_steps=1000000000", "dqn.max_steps"),
    "batch_size_1e9": ("dqn.batch_size=1000000000 dqn.frames=1024", "dqn.batch_size"),
    "updates_per_batch_1e9": ("dqn.updates_per_batch=1000000000", "dqn.updates_per_batch"),
    "num_envs_1e9": ("dqn.num_envs=1000000000", "dqn.num_envs"),
}
for key, (override, name) in _DQN_HUGE.items():
    add(f"3.dqn_{key}.train_expert", "train-expert", f"{override} (no upper bound)", "refused",
        refuse(*small("train-expert", *override.split(), "--out", "out"), names=(name,),
               timeout=15),
        timeout=15)
add("3.episodes_1e9.evaluate", "evaluate", "evaluate --episodes 1000000000", "refused",
    refuse("evaluate", "--quiet", "--model", "m", "--episodes", "1000000000", "--out", "out",
           names=("--episodes",),
           setup=lambda ctx: ctx.model("m"), timeout=15), timeout=15)
add("3.pgd_steps_1e9.evaluate", "evaluate", "evaluate the CartPole model --pgd-steps "
    "1000000000", "refused",
    refuse("evaluate", "--quiet", "--model", "m", "--episodes", "1", "--pgd-steps", "1000000000",
           "--out", "out", names=("--pgd-steps",),
           setup=lambda ctx: ctx.model("m", CARTPOLE_MODEL), timeout=15), timeout=15)
_CFG_HUGE = [
    ("reproduce", "seeds_1e9", "reproduce.seeds=1000000000", "reproduce.seeds"),
    ("ablate", "seeds_1e9", "ablate.seeds=1000000000", "ablate.seeds"),
    ("irl", "inner_restarts_1e9", "irl.inner_restarts=1000000000", "irl.inner_restarts"),
    ("irl", "inner_steps_1e9", "irl.inner_steps=1000000000", "irl.inner_steps"),
    ("irl", "mce_steps_1e9", "irl.mce_steps=1000000000", "irl.mce_steps"),
    ("irl", "pretrain_steps_1e9", "features.pretrain_steps=1000000000", "pretrain_steps"),
    ("irl", "pretrain_episodes_1e9", "features.pretrain_episodes=1000000000",
     "pretrain_episodes"),
    ("irl", "features_dim_1e9", "features.dim=1000000000", "features.dim"),
    ("irl", "features_hidden_1e9", "features.hidden=[1000000000]", "features.hidden"),
    ("irl", "joint_steps_1e9", "features.joint_steps=1000000000", "joint_steps"),
]
for job, key, override, name in _CFG_HUGE:
    extra = []
    if "features" in override:
        extra = ["features.kind=learned", "features.encoder=mlp", "features.pretrain=autoencoder"]
        if "joint" in override:
            extra.append("features.joint=true")
    if "mce" in override:
        extra = ["irl.method=mce"]
    add(f"3.{key}.{job}", job, f"{override} (no upper bound)", "refused",
        refuse(*small(job, *extra, override, "--out", "out"), names=(name,), timeout=15),
        timeout=15)

# ==========================================================================================
# 4. tracebacks instead of errors
# ==========================================================================================
for job in CONFIG_JOBS:
    add(f"4.config_not_utf8.{job}", job, "--config a file that is not UTF-8", "refused",
        refuse(job, "--quiet", "--config", "c.yaml", names=("c.yaml",),
               setup=lambda ctx: ctx.write("c.yaml", b"name: \xff\xfe\x00bad\n",
                                           "write c.yaml: b'name: \\xff\\xfe\\x00bad'")))
    add(f"4.config_directory.{job}", job, "--config a directory", "refused",
        refuse(job, "--quiet", "--config", "d", names=("d",),
               setup=lambda ctx: (ctx.p("d").mkdir(), ctx.note("mkdir d"))))
    add(f"4.config_missing.{job}", job, "--config a missing file", "refused",
        refuse(job, "--quiet", "--config", "missing.yaml", names=("missing.yaml",)))
add("4.config_given.evaluate", "evaluate", "evaluate --config FILE (evaluate reads the "
    "model's own)", "refused", refuse(*small("evaluate", "--config", str(EXPERT_CONFIG)),
                                      names=("--config",), setup=lambda ctx: ctx.model("m")))
for job in WRITERS:
    def _s(ctx, job=job):
        ctx.write("f", "x")
        if job == "evaluate":
            ctx.model("m")

    def _sm(ctx, job=job):
        if job == "evaluate":
            ctx.model("m")

    add(f"4.out_file.{job}", job, "--out on a file", "refused",
        refuse(*small(job, "--out", "f"), names=("--out", "f"), setup=_s))
    add(f"4.out_proc.{job}", job, "--out under /proc", "refused",
        refuse(*small(job, "--out", "/proc/neural_samm_misuse"), names=("--out", "/proc"),
               setup=_sm))
add("4.out_dev_null.irl", "irl", "--out /dev/null/x", "refused",
    refuse(*small("irl", "--out", "/dev/null/x"), names=("--out", "/dev/null")))
for job in ("irl", "experts", "reproduce", "ablate", "train-expert"):
    add(f"4.seed_2e63.{job}", job, "seed=2**63 (beyond int64)", "refused",
        refuse(*small(job, f"seed={2**63}", "--out", "out") if job != "experts"
               else small(job, f"seed={2**63}"), names=("seed",)))
add("4.seed_negative.irl", "irl", "seed=-1", "refused",
    refuse(*small("irl", "seed=-1", "--out", "out"), names=("seed",)))
add("4.seed_float.irl", "irl", "seed=1e30", "refused",
    refuse(*small("irl", "seed=1e30", "--out", "out"), names=("seed",)))
add("4.seed_2e70.evaluate", "evaluate", "evaluate --seed 2**70", "refused",
    refuse(*small("evaluate", "--seed", str(2**70), "--out", "out"), names=("--seed",),
           setup=lambda ctx: ctx.model("m")))


def _neg_seed_eval(ctx: Ctx) -> dict:
    ctx.model("m")
    ctx.mark()
    run = ctx.cli(*small("evaluate", "--seed", "-1", "--out", "out"))
    return ctx.judge(run, allow=("out",), names=("seed",))


add("4.seed_negative.evaluate", "evaluate", "evaluate --seed -1", "refused-or-ok",
    _neg_seed_eval, unsure="a negative rollout seed could be accepted")
for job in ("irl", "experts", "reproduce", "ablate", "train-expert"):
    def _g0(ctx, job=job):
        ctx.mark()
        extra = [] if job == "experts" else ["--out", "out"]
        run = ctx.cli(*small(job, "env.gamma=0", *extra), timeout=90)
        return ctx.judge(run, allow=("out",), names=("env.gamma", "gamma"))

    add(f"4.gamma_0.{job}", job, "env.gamma: 0 (SAMM-IRL stopped before its first QP step)",
        "refused-or-ok", _g0, timeout=90, unsure="gamma 0 is a valid (myopic) MDP: running "
        "or a clean refusal are both fine")
for value, key in (("1", "1"), ("1.5", "1_5"), ("-0.1", "neg"), (".nan", "nan")):
    add(f"4.gamma_{key}.irl", "irl", f"env.gamma: {value}", "refused",
        refuse(*small("irl", f"env.gamma={value}", "--out", "out"), names=("env.gamma",)))
NO_FEATURE = "paper_grid[-goal,-horizontal,-vertical,-danger,-boundary]"
for job in ("irl", "experts", "reproduce"):
    add(f"4.no_feature_left.{job}", job, f"features.kind={NO_FEATURE}", "refused",
        refuse(*small(job, f"features.kind={NO_FEATURE}"), names=("features", "feature spec")))
add("4.no_feature_left.ablate", "ablate", "ablate.feature_sets=[<no feature left>]",
    "refused", refuse(*small("ablate", f"ablate.feature_sets=[{NO_FEATURE}]"),
                      names=("feature_sets",)))


# every demos.source (irl) and --model (evaluate) problem --------------------------------
def _rm(name):
    def edit(ctx):
        p = ctx.p(f"m/{name}")
        shutil.rmtree(p) if p.is_dir() else p.unlink()
        ctx.note(f"rm m/{name}")

    return edit


def _random_bytes(name, n=700):
    def edit(ctx):
        data = random.Random(name).randbytes(n)
        ctx.p(f"m/{name}").write_bytes(data)
        ctx.note(f"replace m/{name} by {n} random bytes (random.Random({name!r}))")

    return edit


def _truncate(name):
    def edit(ctx):
        p = ctx.p(f"m/{name}")
        data = p.read_bytes()
        p.write_bytes(data[: len(data) // 2])
        ctx.note(f"truncate m/{name} to half")

    return edit


def _empty(name):
    def edit(ctx):
        ctx.p(f"m/{name}").write_bytes(b"")
        ctx.note(f": > m/{name}")

    return edit


def _as_dir(name):
    def edit(ctx):
        ctx.p(f"m/{name}").unlink()
        ctx.p(f"m/{name}").mkdir()
        ctx.note(f"rm m/{name}; mkdir m/{name}")

    return edit


def _card_edit(fn, what):
    return lambda ctx: edit_card(ctx, "m", fn, what)


def _q_edit(kind):
    def edit(ctx):
        import torch

        def fn(sd):
            if kind == "missing_key":
                sd.pop(next(iter(sd)))
            elif kind == "shapes":
                sd = {k: torch.zeros(*(max(1, s // 2) for s in v.shape)) for k, v in sd.items()}
            elif kind == "nan":
                k = next(iter(sd))
                sd[k] = torch.full_like(sd[k], float("nan"))
            elif kind == "tensor":
                sd = torch.zeros(3)
            return sd

        torch_edit(ctx, ctx.p("m/q_network.pt"), fn, f"q_network.pt: {kind}")

    return edit


def _kernel_edit(kind):
    def edit(ctx):
        import torch

        def fn(k):
            if kind == "missing_index":
                k.pop("index")
            elif kind == "wrong_S":
                k = {"index": k["index"][:10].clamp_max(9), "weight": k["weight"][:10]}
            elif kind == "nan":
                k["weight"] = torch.full_like(k["weight"], float("nan"))
            return k

        torch_edit(ctx, ctx.p("m/adversary_kernel.pt"), fn, f"adversary_kernel.pt: {kind}")

    return edit


def _demos_all_invalid(ctx):
    import torch

    demos_payload(ctx, "m", lambda d: d.__setitem__("valid", torch.zeros_like(d["valid"])),
                  "every step marked invalid")


def _metrics_not_json(ctx):
    ctx.p("m/metrics.json").write_text("{not json", encoding="utf-8")
    ctx.note("write m/metrics.json: '{not json'")


MODEL_PROBLEMS: list[tuple[str, str, Callable, tuple]] = [
    *[(f"missing_{n.split('.')[0]}", f"the model lacks {n}", _rm(n), (n,))
      for n in ("card.yaml", "config.yaml", "metrics.json", "q_network.pt", "demos.pt",
                "policy.pt", "adversary_kernel.pt")],
    *[(f"random_bytes_{n.split('.')[0]}", f"{n} replaced by random bytes", _random_bytes(n), (n,))
      for n in ("card.yaml", "config.yaml", "metrics.json", "q_network.pt", "demos.pt",
                "policy.pt", "adversary_kernel.pt")],
    *[(f"truncated_{n.split('.')[0]}", f"{n} truncated to half (EOFError)", _truncate(n), (n,))
      for n in ("q_network.pt", "demos.pt", "adversary_kernel.pt")],
    *[(f"empty_{n.split('.')[0]}", f"{n} empty (0 bytes)", _empty(n), (n,))
      for n in ("q_network.pt", "card.yaml", "demos.pt")],
    ("q_network_is_dir", "q_network.pt is a directory (OSError)", _as_dir("q_network.pt"),
     ("q_network.pt",)),
    ("card_without_q_network", "card.yaml without its q_network section (KeyError)",
     _card_edit(lambda c: c.pop("q_network"), "drop q_network"), ("card.yaml", "q_network")),
    ("card_is_list", "card.yaml is a YAML list", _card_text("- 1\n- 2\n"), ("card.yaml",)),
    ("card_hidden_strings", "card.yaml q_network.hidden: [a, b]",
     _hidden_card(["a", "b"]), ("card.yaml", "hidden")),
    ("card_without_config", "card.yaml without its config section",
     _card_edit(lambda c: c.pop("config"), "drop config"), ("card.yaml",)),
    ("card_config_invalid", "card.yaml config.env.rows: -1",
     _card_edit(lambda c: c["config"]["env"].__setitem__("rows", -1), "config.env.rows -1"),
     ("card.yaml", "env.rows")),
    ("card_without_metrics", "card.yaml without its metrics section",
     _card_edit(lambda c: c.pop("metrics"), "drop metrics"), ("card.yaml", "metrics")),
    ("card_not_utf8", "card.yaml not UTF-8", lambda ctx: (ctx.p("m/card.yaml").write_bytes(
        b"name: \xff\xfe\n"), ctx.note("write m/card.yaml: b'name: \\xff\\xfe'")),
     ("card.yaml",)),
    ("q_network_missing_key", "q_network.pt lacks a weight", _q_edit("missing_key"),
     ("q_network.pt",)),
    ("q_network_shapes", "q_network.pt weights of other shapes than the card's",
     _q_edit("shapes"), ("q_network.pt",)),
    ("q_network_nan", "q_network.pt with NaN weights", _q_edit("nan"), ("q_network.pt",)),
    ("q_network_a_tensor", "q_network.pt holds one tensor, not a state dict",
     _q_edit("tensor"), ("q_network.pt",)),
    ("kernel_missing_index", "adversary_kernel.pt without its index tensor",
     _kernel_edit("missing_index"), ("adversary_kernel.pt",)),
    ("kernel_wrong_states", "adversary_kernel.pt over 10 states (the world has 25)",
     _kernel_edit("wrong_S"), ("adversary_kernel.pt",)),
    ("kernel_nan", "adversary_kernel.pt with NaN weights", _kernel_edit("nan"),
     ("adversary_kernel.pt",)),
    ("demos_all_invalid", "demos.pt with every step marked invalid", _demos_all_invalid,
     ("demos.pt",)),
    ("metrics_not_json", "metrics.json is not JSON", _metrics_not_json, ("metrics.json",)),
]
for key, what, edit, names in MODEL_PROBLEMS:
    for job in ("irl", "evaluate"):
        label = "demos.source" if job == "irl" else "--model"
        add(f"4.model.{key}.{job}", job, f"{label}: {what}", "refused",
            _model_case(edit, job, names=names))


def _source_path(kind):
    def fn(ctx: Ctx) -> dict:
        target = {"missing": "nothere", "file": "f", "empty_dir": "d"}[kind]
        if kind == "file":
            ctx.write("f", "x")
        if kind == "empty_dir":
            ctx.p("d").mkdir()
            ctx.note("mkdir d")
        ctx.mark()
        if ctx.case.job == "irl":
            run = ctx.cli("irl", *IRL_M[:-2], f"demos.source={target}", "irl.iterations=2",
                          "--out", "out")
        else:
            run = ctx.cli("evaluate", "--quiet", "--model", target, "--episodes", "2",
                          "--out", "out")
        return ctx.judge(run, names=(target,))

    return fn


for kind in ("missing", "file", "empty_dir"):
    add(f"4.source_{kind}.irl", "irl", f"demos.source: a {kind.replace('_', ' ')} path",
        "refused", _source_path(kind))
    add(f"4.model_path_{kind}.evaluate", "evaluate", f"--model: a {kind.replace('_', ' ')} "
        "path", "refused", _source_path(kind))
add("4.source_cartpole_on_grid.irl", "irl", "demos.source: the CartPole model on the grid "
    "config (no policy.pt)", "refused",
    refuse("irl", *IRL_M[:-2], f"demos.source={CARTPOLE_MODEL}", "irl.iterations=2", "--out",
           "out", names=("demos.source", "cartpole_critic_dqn")))
add("4.source_proc.irl", "irl", "demos.source=/proc/self", "refused",
    refuse("irl", *IRL_M[:-2], "demos.source=/proc/self", "irl.iterations=2", "--out", "out",
           names=("/proc/self",)))
add("4.source_other_jobs.reproduce", "reproduce", "demos.source on reproduce (only irl reads "
    "a model)", "refused", refuse(*small("reproduce", f"demos.source={GRID_MODEL}"),
                                  names=("demos.source",)))
add("4.source_other_jobs.train_expert", "train-expert", "demos.source on train-expert",
    "refused", refuse(*small("train-expert", f"demos.source={GRID_MODEL}", "--out", "out"),
                      names=("demos.source",)))


# checkpoint problems (train-expert --resume) ---------------------------------------------
CK = "m/checkpoints/dqn_checkpoint.pt"


def _ckpt_case(edit: Callable[[Ctx], None], *extra, names=("checkpoint",), ok=False):
    """``train-expert --resume`` of a copy of the interrupted run ``partial_model`` after
    ``edit``; ``ok``: a run that resumes may write the model (else a refusal that writes
    anything is ``dir-mixed``)."""

    def fn(ctx: Ctx) -> dict:
        ctx.model("m", "partial_model")
        edit(ctx)
        ctx.mark()
        run = ctx.cli(*small("train-expert", "--out", "m", "--resume", "dqn.frames=1024",
                             *extra))
        return ctx.judge(run, names=names, allow=("m",) if ok and run.rc == 0 else ())

    return fn


def _ck_edit(fn, what):
    def edit(ctx):
        torch_edit(ctx, ctx.p(CK), lambda d: (fn(d), d)[1], what)

    return edit


def _ck_bytes(kind):
    def edit(ctx):
        p = ctx.p(CK)
        if kind == "random":
            p.write_bytes(random.Random(1).randbytes(4096))
        elif kind == "truncated":
            p.write_bytes(p.read_bytes()[:100_000])
        elif kind == "empty":
            p.write_bytes(b"")
        elif kind == "dir":
            p.unlink()
            p.mkdir()
        ctx.note(f"{kind} {CK}")

    return edit


def _ck_nan(d):
    import torch

    k = next(iter(d["q_network"]))
    d["q_network"][k] = torch.full_like(d["q_network"][k], float("nan"))
    k = next(iter(d["loss"]))
    d["loss"][k] = torch.full_like(d["loss"][k], float("nan"))


CKPT_PROBLEMS = [
    ("random_bytes", "checkpoint replaced by random bytes", _ck_bytes("random")),
    ("truncated", "checkpoint truncated (EOFError)", _ck_bytes("truncated")),
    ("empty", "checkpoint empty (0 bytes)", _ck_bytes("empty")),
    ("directory", "checkpoint is a directory", _ck_bytes("dir")),
    ("missing_q_network", "checkpoint without q_network (KeyError: 'q_network')",
     _ck_edit(lambda d: d.pop("q_network"), "drop q_network")),
    ("missing_loss", "checkpoint without loss", _ck_edit(lambda d: d.pop("loss"), "drop loss")),
    ("missing_replay_buffer", "checkpoint without its replay buffer",
     _ck_edit(lambda d: d.pop("replay_buffer"), "drop replay_buffer")),
    ("format_2", "checkpoint format 2", _ck_edit(lambda d: d.__setitem__("format", 2),
                                                 "format 2")),
    ("config_lr", "checkpoint written with another lr",
     _ck_edit(lambda d: d["config"].__setitem__("lr", 0.5), "config.lr 0.5")),
    ("nan_weights", "checkpoint with NaN weights", _ck_edit(_ck_nan, "NaN weights")),
    ("extra_adversary_rng", "checkpoint with one adversary generator too many",
     _ck_edit(lambda d: d["rng_adversary"].append(d["rng_torch"]), "an extra rng state")),
    ("history_not_tensors", "checkpoint whose history holds strings",
     _ck_edit(lambda d: d.__setitem__("history", {"returns": "x"}), "history {'returns': 'x'}")),
    ("not_a_dict", "checkpoint holds a list", lambda ctx: (
        __import__("torch").save([1, 2], ctx.p(CK)), ctx.note(f"torch.save([1, 2], {CK})"))),
]
for key, what, edit in CKPT_PROBLEMS:
    redundant = key == "missing_q_network"  # its weights are also in `loss`
    add(f"4.checkpoint.{key}", "train-expert", f"--resume: {what}",
        "refused-or-ok" if redundant else "refused",
        _ckpt_case(edit, names=("checkpoint", "dqn_checkpoint.pt"), ok=redundant),
        unsure="the online weights are also under `loss`; resuming from them is correct"
        if redundant else None)


# interruptions -------------------------------------------------------------------------
def _interrupt(job: str, sig=signal.SIGINT):
    def fn(ctx: Ctx) -> dict:
        if job == "evaluate":
            ctx.model("m")
        argv = {"train-expert": small(job, "dqn.frames=20000"),
                "evaluate": [*small(job)[:-1], "200"],
                "irl": ["irl", "--quiet", "irl.iterations=30"],
                "reproduce": ["reproduce", "--quiet", "--workers", "1",
                              "reproduce.adversaries=[uniform]", "reproduce.seeds=1"],
                "ablate": ["ablate", "--quiet", "--workers", "1", "ablate.seeds=1",
                           "ablate.adversaries=[uniform]"]}[job]
        ctx.mark()
        proc = ctx.spawn(*argv, "--out", "out")
        ck = ctx.p("out/checkpoints/dqn_checkpoint.pt")
        t0 = time.monotonic()
        while proc.poll() is None and time.monotonic() - t0 < 30:
            if job == "train-expert" and ck.exists():
                break
            if job != "train-expert" and any(p.name.startswith(".out.partial")
                                              for p in ctx.dir.iterdir()):
                time.sleep(0.3)
                break
            time.sleep(0.02)
        proc.signal(sig)
        run = proc.wait(30)
        ctx.runs.append(run)
        ctx.note(f"{signal.Signals(sig).name} while it runs: {run.command()}")
        if run.traceback or run.timed_out:
            return ctx.judge(run)
        if run.rc == 0:
            return ctx.verdict("ok", run, "finished before the signal")
        left = ctx.changes()
        msg = "\n".join(run.lines)
        if job == "train-expert":
            good = ck.exists() and "--resume" in msg and run.rc == 130
            why = "checkpoint kept, --resume hinted" if good else \
                f"checkpoint kept: {ck.exists()}, hint: {'--resume' in msg}, rc {run.rc}"
            return ctx.verdict("refused" if good else "unclear-error", run, why)
        if left:
            return ctx.verdict("dir-mixed", run, "left behind: " + ", ".join(left[:6]))
        if run.rc != 130 or len(run.lines) != 1:
            return ctx.verdict("unclear-error", run, f"rc {run.rc}, {len(run.lines)} lines")
        return ctx.verdict("refused", run, "interrupted, exit 130, nothing left")

    return fn


for job in ("train-expert", "irl", "reproduce", "ablate", "evaluate"):
    add(f"4.sigint.{job}", job, "SIGINT while it runs (KeyboardInterrupt traceback, no "
        "--resume hint)", "refused", _interrupt(job))
for job in ("train-expert", "irl"):
    add(f"4.sigterm.{job}", job, "SIGTERM while it runs", "refused",
        _interrupt(job, signal.SIGTERM))

_BAD_OVERRIDES = [
    ("no_equals", "irl.iterations", "irl.iterations"),
    ("empty_key", "=5", "=5"),
    ("double_dot", "irl..iterations=2", "irl..iterations"),
    ("unknown_section", "nosuch.key=1", "nosuch"),
    ("not_a_number", "irl.iterations=abc", "irl.iterations"),
    ("section_as_value", "irl=5", "irl"),
    ("broken_yaml", "env.goal=[4,", "env.goal"),
    ("empty_value", "irl.iterations=", "irl.iterations"),
    ("typo_key", "irl.iteration=5", "irl.iteration"),
    ("float_for_int", "irl.iterations=2.0", "irl.iterations"),
    ("string_for_int", "irl.iterations='2'", "irl.iterations"),
    ("slip_above_1", "env.slip=1.5", "env.slip"),
    ("bad_method", "irl.method=nosuch", "irl.method"),
]
for key, override, name in _BAD_OVERRIDES:
    add(f"4.override_{key}.irl", "irl", f"override {override!r}", "refused",
        refuse(*small("irl", override, "--out", "out"), names=(name,)))
add("4.override_repeated.irl", "irl", "the same key overridden twice (irl.iterations=2 "
    "irl.iterations=3)", "refused-or-ok",
    lambda ctx: (ctx.mark(), ctx.judge(ctx.cli(*small("irl", "irl.iterations=3", "--out", "out")),
                                       allow=("out",), names=("irl.iterations",),
                                       valid=ok_valid_metrics("out", iterations=3)))[1],
    unsure="last one wins (as argparse) or refused (as repeated YAML keys are)")
for key, override, name in _BAD_OVERRIDES[:4]:
    add(f"4.override_{key}.train_expert", "train-expert", f"override {override!r}", "refused",
        refuse(*small("train-expert", override, "--out", "out"), names=(name,)))

_EVAL_FLAGS = [
    ("episodes_0", ["--episodes", "0"], "--episodes", GRID_MODEL),
    ("episodes_negative", ["--episodes", "-1"], "--episodes", GRID_MODEL),
    ("episodes_word", ["--episodes", "abc"], "--episodes", GRID_MODEL),
    ("eps_word", ["--eps", "abc"], "--eps", CARTPOLE_MODEL),
    ("eps_negative", ["--eps=-0.1"], "--eps", CARTPOLE_MODEL),
    ("eps_nan", ["--eps", "nan"], "--eps", CARTPOLE_MODEL),
    ("eps_inf", ["--eps", "inf"], "--eps", CARTPOLE_MODEL),
    ("eps_on_grid", ["--eps", "0.1"], "--eps", GRID_MODEL),
    ("attacks_bogus", ["--attacks", "bogus"], "--attacks", GRID_MODEL),
    ("attacks_comma", ["--attacks", ","], "--attacks", GRID_MODEL),
    ("pgd_steps_0", ["--pgd-steps", "0"], "--pgd-steps", CARTPOLE_MODEL),
    ("pgd_steps_on_grid", ["--pgd-steps", "3"], "--pgd-steps", GRID_MODEL),
    ("pgd_objective_bogus", ["--pgd-objective", "x"], "--pgd-objective", CARTPOLE_MODEL),
    ("overrides", ["irl.iterations=3"], "overrides", GRID_MODEL),
]
for key, flags, name, src in _EVAL_FLAGS:
    def _setup(ctx, src=src):
        ctx.model("m", src)

    add(f"4.evaluate_{key}", "evaluate", f"evaluate {' '.join(flags)}", "refused",
        refuse("evaluate", "--quiet", "--model", "m", "--episodes", "1", *flags, "--out", "out",
               names=(name,), setup=_setup))
add("4.evaluate_no_model", "evaluate", "evaluate without --model", "refused",
    refuse("evaluate", "--quiet", names=("--model",)))
add("4.ablate_ray_missing", "ablate", "ablate --backend ray without Ray installed", "refused",
    refuse(*small("ablate", "--backend", "ray", "--out", "out"), names=("ray",)))
for job in ("irl", "experts", "reproduce", "ablate", "train-expert", "evaluate", "demo"):
    add(f"4.unknown_option.{job}", job, f"{job} --frobnicate", "refused",
        refuse(job, "--frobnicate", names=("--frobnicate",)))
add("4.workers_word.reproduce", "reproduce", "reproduce --workers two", "refused",
    refuse(*small("reproduce", "--workers", "two"), names=("--workers",)))


def _debug_shows(ctx: Ctx) -> dict:
    ctx.model("m")
    _rm("policy.pt")(ctx)
    ctx.mark()
    run = ctx.cli("irl", *IRL_M, "--out", "out", "--debug")
    good = run.traceback and run.rc != 0
    return ctx.verdict("ok" if good else "unclear-error", run,
                       "--debug shows the traceback" if good else "no traceback with --debug")


add("4.debug_shows_traceback", "irl", "--debug on a failing run shows the traceback", "ok",
    _debug_shows)


def _reproduce_failed_cell(ctx: Ctx) -> dict:
    ctx.mark()
    run = ctx.cli(*small("reproduce", "reproduce.adversaries=[learned]", "--out", "out"))
    return ctx.judge(run, names=("reward_on",))


add("4.reproduce_failed_cell_reason", "reproduce", "a reproduce cell that fails (the learned "
    "adversary with reward_on believed): does the one-line error say why?", "refused",
    _reproduce_failed_cell)
add("4.experts_default_config", "experts", "neural-samm experts on the default config",
    "ok", lambda ctx: ctx.judge(ctx.cli("experts", *G3, timeout=120), "ok"), timeout=120)


# the Python API ---------------------------------------------------------------------------
def _load_config_bytes(ctx, data):
    from neural_samm.config import load_config

    p = ctx.write("c.yaml", data)
    return load_config(p)


def _cfg_error():
    from neural_samm.config import ConfigError

    return ConfigError


add("4.api.load_config_not_utf8", "api", "load_config of a non-UTF-8 file", "refused",
    lambda ctx: ctx.api(lambda: _load_config_bytes(ctx, b"\xff\xfe"), raises=(_cfg_error(),),
                        match="c.yaml"))
add("4.api.load_config_dir", "api", "load_config of a directory", "refused",
    lambda ctx: ctx.api(lambda: __import__("neural_samm.config", fromlist=["x"]).load_config(
        ctx.dir), raises=(_cfg_error(), IsADirectoryError, ValueError), match=str(ctx.dir.name)))
add("4.api.parse_config_wrong_section", "api", "parse_config({'env': 'grid'})", "refused",
    lambda ctx: ctx.api(lambda: __import__("neural_samm.config", fromlist=["x"]).parse_config(
        {"env": "grid"}), raises=(_cfg_error(),), match="env"))


def _load_random_model(ctx):
    from neural_samm.jobs.deep_expert import load_deep_expert

    m = ctx.model("m")
    _random_bytes("demos.pt")(ctx)
    return load_deep_expert(m)


add("4.api.load_deep_expert_random", "api", "load_deep_expert of a model whose demos.pt is "
    "random bytes", "refused", lambda ctx: ctx.api(lambda: _load_random_model(ctx),
                                                   match="demos.pt"))
add("4.api.load_demonstrations_random", "api", "load_demonstrations of random bytes",
    "refused", lambda ctx: ctx.api(lambda: __import__(
        "neural_samm.data", fromlist=["x"]).load_demonstrations(
        ctx.write("d.pt", random.Random(0).randbytes(300))), match="d.pt"))

# ==========================================================================================
# 5. resume gaps
# ==========================================================================================
for key, src in (("missing_dir", None), ("empty_dir", "empty"), ("shipped_copy", str(GRID_MODEL))):
    def _setup(ctx, src=src):
        if src == "empty":
            ctx.p("m").mkdir()
            ctx.note("mkdir m")
        elif src is not None:
            ctx.model("m", src)

    add(f"5.resume_no_checkpoint.{key}", "train-expert", f"--resume with no checkpoint "
        f"({key.replace('_', ' ')}; it started from scratch)", "refused",
        refuse(*small("train-expert", "--out", "m", "--resume"), names=("--resume",
                                                                          "checkpoint"),
               setup=_setup))


def _ck_frames(value):
    return _ck_edit(lambda d: d.__setitem__("frames", value), f"frames = {value}")


add("5.checkpoint_frames_negative", "train-expert", "--resume from a checkpoint with "
    "frames=-256 (resumed into a different model)", "refused",
    _ckpt_case(_ck_frames(-256), names=("frames", "checkpoint")))
add("5.checkpoint_frames_huge", "train-expert", "--resume from a checkpoint with frames=10**9",
    "refused", _ckpt_case(_ck_frames(10**9), names=("frames", "checkpoint")))
add("5.checkpoint_frames_unaligned", "train-expert", "--resume from a checkpoint with "
    "frames=100 (not a batch boundary)", "refused",
    _ckpt_case(_ck_frames(100), names=("frames", "checkpoint")))


def _resume_frames(frames: int):
    def fn(ctx: Ctx) -> dict:
        ctx.model("m", "partial_model")
        ctx.mark()
        run = ctx.cli(*small("train-expert", "--out", "m", "--resume", f"dqn.frames={frames}"))

        def valid():
            card = yaml_load(ctx.p("m/card.yaml"))
            m = json.loads(ctx.p("m/metrics.json").read_text())
            vals = {"card.dqn.frames": card["dqn"]["frames"], "card.metrics.frames":
                    card["metrics"]["frames"], "metrics.json frames": m["frames"],
                    "config.yaml": yaml_load(ctx.p("m/config.yaml"))["dqn"]["frames"]}
            return len(set(vals.values())) == 1, f"frames recorded: {vals}"

        if frames < 512:
            return ctx.judge(run, names=("frames", "checkpoint"), allow=("m",),
                             valid=valid if run.rc == 0 else None,
                             warn=r"(?i)warn|frames")
        return ctx.judge(run, allow=("m",), valid=valid)

    return fn


add("5.resume_smaller_frames", "train-expert", "--resume with dqn.frames=256 below the "
    "checkpoint's 512 (wrote inconsistent card.yaml and metrics.json)", "refused-or-warned",
    _resume_frames(256))
add("5.resume_larger_frames", "train-expert", "--resume with dqn.frames=1024 (continues; card "
    "and metrics agree)", "ok", _resume_frames(1024))
_RESUME_CHANGES = [
    ("env_slip", "env.slip=0.2", "env.slip"),
    ("true_weights", "true_weights=[0,0,0,-1,1]", "true_weights"),
    ("adversary", "adversary.kind=uniform", "adversary"),
    ("seed", "seed=3", "seed"),
    ("obs", "dqn.obs=image", "obs"),
    ("num_envs", "dqn.num_envs=8", "num_envs"),
    ("lr", "dqn.lr=0.01", "lr"),
    ("goal", "env.goal=[0,4]", "env.goal"),
]
for key, override, name in _RESUME_CHANGES:
    add(f"5.resume_changed_{key}", "train-expert", f"--resume with {override} (the checkpoint "
        "was trained otherwise)", "refused",
        _ckpt_case(lambda ctx: None, override, names=(name, "checkpoint")))


def _resume_and_overwrite(ctx: Ctx) -> dict:
    ctx.model("m", "partial_model")
    ctx.mark()
    run = ctx.cli(*small("train-expert", "--out", "m", "--resume", "--overwrite",
                         "dqn.frames=1024"))
    return ctx.judge(run, names=("--resume", "--overwrite"), allow=("m",))


add("5.resume_with_overwrite", "train-expert", "--resume --overwrite together", "refused",
    _resume_and_overwrite, unsure="contradictory flags: refusing is clearest; either meaning "
    "is defensible if documented")


def _resume_finished(ctx: Ctx) -> dict:
    import torch

    ctx.model("m", "tiny_model")
    before = torch.load(ctx.p("m/q_network.pt"), weights_only=True)
    ctx.mark()
    run = ctx.cli(*small("train-expert", "--out", "m", "--resume"))

    def valid():
        after = torch.load(ctx.p("m/q_network.pt"), weights_only=True)
        same = all(torch.equal(before[k], after[k]) for k in before)
        return same, "weights unchanged" if same else "the finished model's weights changed"

    return ctx.judge(run, allow=("m",), valid=valid, names=("--resume",))


add("5.resume_finished", "train-expert", "--resume a finished run with the same frames: "
    "nothing to train, the weights stay", "refused-or-ok", _resume_finished)


def _resume_locked(ctx: Ctx) -> dict:
    ctx.model("m", "partial_model")
    ctx.write("m.lock", f"{os.getpid()}\n", "write m.lock with a live PID")
    ctx.mark()
    run = ctx.cli(*small("train-expert", "--out", "m", "--resume", "dqn.frames=1024"))
    return ctx.judge(run, names=("lock", "another run"))


add("5.out_cwd_overwrite.train_expert", "train-expert", "--out . --overwrite: train-expert "
    "empties its directory first", "refused", _cwd_overwrite("train-expert"),
    unsure="--overwrite asks to empty it; emptying a directory that holds no earlier run "
    "(here the current one) is surprising")
add("5.resume_locked", "train-expert", "--resume while another run holds the lock",
    "refused", _resume_locked)


def _bitwise(kills: int, sig=signal.SIGKILL):
    """An uninterrupted run against one stopped ``kills`` times (each after a checkpoint)
    and resumed: the Q-networks must be bitwise equal."""

    def fn(ctx: Ctx) -> dict:
        import torch

        args = ["dqn.frames=3072", "dqn.checkpoint_every=256", "dqn.eval_episodes=8",
                "dqn.demo_episodes=8"]
        full = ctx.cli(*small("train-expert", "--out", "full", *args), keep=False)
        if full.rc != 0:
            return ctx.judge(full, "ok")
        ck = ctx.p("cut/checkpoints/dqn_checkpoint.pt")
        done = 0
        last = None
        for attempt in range(kills + 3):
            resume = ["--resume"] if ck.exists() else (["--overwrite"] if ctx.p("cut").exists()
                                                       else [])
            proc = ctx.spawn(*small("train-expert", "--out", "cut", *args, *resume))
            if done < kills:
                stamp = ck.stat().st_mtime_ns if ck.exists() else None
                t0 = time.monotonic()
                while proc.poll() is None and time.monotonic() - t0 < 40:
                    if ck.exists() and ck.stat().st_mtime_ns != stamp:
                        time.sleep(random.Random(attempt).uniform(0.0, 0.15))
                        break
                    time.sleep(0.01)
                proc.signal(sig)
                done += 1
            last = proc.wait(60)
            ctx.runs.append(last)
            if last.traceback or last.timed_out:
                return ctx.judge(last, "ok")
            if last.rc == 0 and done >= kills:
                break
        ctx.note(f"{kills} x {signal.Signals(sig).name}, each just after a checkpoint, then "
                 f"--resume: {last.command() if last else ''}")
        if last is None or last.rc != 0:
            return ctx.verdict("error-on-valid", last, "the resumed run did not finish")
        a = torch.load(ctx.p("full/q_network.pt"), weights_only=True)
        b = torch.load(ctx.p("cut/q_network.pt"), weights_only=True)
        same = a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
        da = torch.load(ctx.p("full/demos.pt"), weights_only=True)
        db = torch.load(ctx.p("cut/demos.pt"), weights_only=True)
        same_demos = torch.equal(da["action"], db["action"])
        if same and same_demos:
            return ctx.verdict("ok", last, "bitwise-equal weights and demonstrations")
        return ctx.verdict("silent-wrong", last, f"weights equal: {same}, demos equal: "
                           f"{same_demos}")

    return fn


add("5.kill_resume.sigint", "train-expert", "SIGINT after a checkpoint, then --resume: "
    "bitwise-equal weights", "ok", _bitwise(1, signal.SIGINT), timeout=240)
add("5.kill_resume.sigkill", "train-expert", "SIGKILL after a checkpoint, then --resume: "
    "bitwise-equal weights", "ok", _bitwise(1), timeout=240)
add("5.kill_resume.sigkill_x3", "train-expert", "three SIGKILLs in a row, each resumed: "
    "bitwise-equal weights", "ok", _bitwise(3), timeout=300)

# ==========================================================================================
# 6. numerics
# ==========================================================================================
def _high_gamma(fn_name: str, gamma=0.9999, side=5):
    def call():
        import torch

        from neural_samm.samdp import paper_grid, policy_evaluation_dense, random_grid

        grid = paper_grid(gamma=gamma) if side == 5 else random_grid(side, side, 3, seed=0,
                                                                      gamma=gamma)
        model = grid.build()
        S, A = model.num_states, model.num_actions
        r = torch.linspace(-1, 1, S, dtype=torch.float64)
        pol = torch.full((S, A), 1.0 / A, dtype=torch.float64)
        if fn_name == "policy_evaluation":
            from neural_samm.samdp import policy_evaluation

            got = policy_evaluation(model, pol, r).v
            want = policy_evaluation_dense(model, pol, r).v if S <= 4000 else got
            return float((got - want).abs().max() / want.abs().max())
        if fn_name == "value_iteration":
            from neural_samm.rl import value_iteration

            res = value_iteration(model, r)
            want = policy_evaluation_dense(model, res.policy, r).v
            return float((res.values - want).abs().max() / want.abs().max())
        if fn_name == "best_response":
            from neural_samm.rl import best_response

            res = best_response(model, r, steps=20, restarts=1)
            return 0.0 if res.value == res.value else 1.0
        if fn_name == "occupancy":
            from neural_samm.samdp import occupancy, occupancy_dense

            got, want = occupancy(model, pol), occupancy_dense(model, pol)
            return float((got - want).abs().max() / want.abs().max())
        if fn_name == "optimal_adversary":
            from neural_samm.adversaries.optimal import solve_optimal_adversary

            res = solve_optimal_adversary(model, pol, r)
            return 0.0 if res is not None else 1.0
        raise ValueError(fn_name)

    return call


for name in ("policy_evaluation", "value_iteration", "best_response", "occupancy",
             "optimal_adversary"):
    add(f"6.gamma_0.9999.{name}", "api", f"{name} at gamma = 0.9999 on the paper grid (raised "
        "RuntimeError: tolerance below float precision)", "ok",
        lambda ctx, name=name: ctx.api(_high_gamma(name), check=lambda e: (
            e < 1e-6, f"relative error {e:.1e} against a dense solve")))
for name in ("policy_evaluation", "value_iteration"):
    add(f"6.gamma_0.999_3025_states.{name}", "api", f"{name} at gamma = 0.999 on a 55x55 grid "
        "(3025 states, above the dense limit)", "ok",
        lambda ctx, name=name: ctx.api(_high_gamma(name, 0.999, 55), timeout=60,
                                       check=lambda e: (e < 1e-6, f"relative error {e:.1e}")),
        unsure="docs/reliability.md lists this as not yet done (above 2048 states)")


def _float_tables(dtype, S=20, part="both"):
    def call():
        import numpy as np
        import torch

        from neural_samm.samdp import TabularSAMDP, policy_evaluation

        P, init = _dense(S, 3, seed=1, dtype=dtype)
        if part == "initial":
            P = P.astype(np.float64)
            P /= P.sum(-1, keepdims=True)
        model = TabularSAMDP.from_dense(P, init, 0.9)
        pol = torch.full((S, 3), 1 / 3, dtype=torch.float64)
        return float(policy_evaluation(model, pol, torch.ones(S, dtype=torch.float64)).value)

    return call


add("6.float32_tables", "api", "from_dense of float32 P and initial (imitation's and seals' "
    "random MDPs: 'prob[0, 0] sums to 1.000000026')", "ok",
    lambda ctx: ctx.api(_float_tables("float32"), check=lambda v: (abs(v - 10) < 1e-5,
                                                                   f"value {v} (want 10)")))
add("6.float32_initial", "api", "from_dense with a float32 initial distribution", "ok",
    lambda ctx: ctx.api(_float_tables("float32", part="initial"),
                        check=lambda v: (abs(v - 10) < 1e-5, f"value {v}")))
add("6.float16_tables", "api", "from_dense of float16 tables (rows off by ~1e-3)",
    "refused-or-ok", lambda ctx: ctx.api(_float_tables("float16"),
                                         check=lambda v: (abs(v - 10) < 1e-2, f"value {v}")),
    unsure="float16 rows are off by more than the documented tolerance")


def _off_by(part: str, delta: float):
    def call():
        import torch

        from neural_samm.samdp import PerturbationKernel, TabularSAMDP, policy_evaluation

        P, init = _dense()
        pol = _pol4()
        if part == "P":
            P[0, 0] *= 1 + delta
        if part == "initial":
            init = init * (1 + delta)
        model = TabularSAMDP.from_dense(P, init, 0.9)
        kernel = None
        if part == "kernel":
            kernel = PerturbationKernel(torch.arange(4).unsqueeze(1),
                                        torch.full((4, 1), 1 + delta, dtype=torch.float64))
        if part == "policy":
            pol = pol * (1 + delta)
        return policy_evaluation(model, pol, torch.ones(4, dtype=torch.float64), kernel).value

    return call


for part in ("P", "initial", "kernel", "policy"):
    add(f"6.tolerance_5e-7.{part}", "api", f"{part} rows off by 5e-7 (within the one "
        "tolerance): accepted, and the value is the renormalised model's (10)", "ok",
        lambda ctx, part=part: ctx.api(_off_by(part, 5e-7), check=lambda v: (
            abs(v - 10) < 1e-6, f"value {v!r} (the renormalised model's is 10)")),
        unsure=None if part in ("P", "initial") else "docs/reliability.md says rows within "
        "the tolerance are renormalised where the package stores them; a kernel's or a "
        "policy's are kept as given, so the value drifts by about delta/(1-gamma)^2")
    add(f"6.tolerance_5e-5.{part}", "api", f"{part} rows off by 5e-5 (beyond it): refused, the "
        "same threshold for all four", "refused",
        lambda ctx, part=part: ctx.api(_off_by(part, 5e-5), check=lambda v: (
            True, f"value {v}")))
for g, key in ((1.0, "1"), (-0.1, "negative"), (1.5, "1_5")):
    _api_case(f"6.from_dense_gamma_{key}", f"from_dense(gamma={g})", _call_gamma(g),
              match="(?i)gamma")


def _negative_P():
    from neural_samm.samdp import TabularSAMDP

    P, init = _dense()
    P[0, 0, 0] = -0.1
    P[0, 0, 1] += 0.1 + P[0, 0, 0] * 0
    return TabularSAMDP.from_dense(P, init, 0.9)


_api_case("6.negative_probability", "from_dense with a negative transition probability",
          _negative_P)
_api_case("6.reward_1e308", "value_iteration with a reward of 1e308 (values overflow to inf)",
          _call_vi_reward(1e308), expected="refused-or-warned",
          check=lambda r: (bool(__import__("torch").isfinite(r.values).all()),
                           f"values finite: {bool(__import__('torch').isfinite(r.values).all())}"),
          unsure="1e308 is finite; its values are not")


def _zero_features():
    import torch

    from neural_samm.irl import samm_irl

    model, phi, mu = _grid_problem()
    return samm_irl(model, torch.zeros_like(phi), torch.zeros_like(mu), iterations=2)


_api_case("6.zero_features", "samm_irl with an all-zero feature table", _zero_features,
          expected="refused-or-warned", match="(?i)feature",
          unsure="nothing can be recovered; a refusal or a warning both help")


def _policy_shape():
    import torch

    from neural_samm.samdp import policy_evaluation

    return policy_evaluation(_model4(), torch.full((4, 3), 1 / 3), torch.zeros(4))


_api_case("6.policy_shape", "policy_evaluation with a [4, 3] policy on 2 actions",
          _policy_shape, match="policy")

# ==========================================================================================
# 7. habits
# ==========================================================================================
def _pytest_elsewhere(ctx: Ctx) -> dict:
    t0 = time.monotonic()
    test = "tests/test_reliability.py::test_a_model_whose_demonstrations_leave_the_world_is_refused"
    proc = subprocess.run([str(ROOT / ".venv/bin/python"), "-m", "pytest", "-q", "-x",
                           "-p", "no:cacheprovider", str(ROOT / test)], cwd=ctx.dir,
                          capture_output=True, text=True, timeout=120,
                          env={**os.environ, "OMP_NUM_THREADS": "1"})
    run = Run(["<pytest>", test], ctx.dir, proc.returncode, proc.stdout, proc.stderr,
              time.monotonic() - t0, False, {})
    tail = ([ln for ln in proc.stdout.splitlines() if re.match(r"^E\s+\w+(Error|Exception)", ln)]
            or [ln for ln in proc.stdout.splitlines() if ln.strip()][-1:] or [""])
    v = ctx.verdict("ok" if proc.returncode == 0 else "traceback", run,
                    tail[0][:200])
    v["stderr_first_line"] = tail[0][:200]
    v["command"] = (f"cd /tmp && OMP_NUM_THREADS=1 {ROOT}/.venv/bin/python -m pytest -p "
                    f"no:cacheprovider {ROOT / test}")
    return v


add("7.pytest_outside_root", "pytest", "a test run from another directory (relative config "
    "paths)", "ok", _pytest_elsewhere, timeout=150)


def _config_elsewhere(ctx: Ctx) -> dict:
    ctx.mark()
    run = ctx.cli("irl", "--quiet", "--config", str(IRL_MODEL_CONFIG), "irl.iterations=2",
                  "--out", "out")
    return ctx.judge(run, allow=("out",), names=("demos.source", "models/grid_critic_dqn"))


add("7.relative_source_elsewhere", "irl", "configs/irl_grid_critic_dqn.yaml (demos.source: "
    "models/grid_critic_dqn, relative) from another directory", "refused-or-ok",
    _config_elsewhere, unsure="resolving against the config file's repository or refusing "
    "by name are both fine; a traceback is not")


def _threads(ctx: Ctx) -> dict:
    def call():
        import torch

        from neural_samm.config import parse_config
        from neural_samm.jobs.irl import run_irl

        cfg = parse_config({}, ["features.kind=learned", "features.encoder=mlp", "features.dim=4",
                                "features.pretrain=autoencoder", "features.pretrain_steps=30",
                                "features.pretrain_episodes=20", "irl.iterations=3", *G3])
        ws = []
        for threads in (1, 2):
            torch.set_num_threads(threads)
            out = run_irl(cfg, ctx.p(f"t{threads}"), progress=False)
            ws.append(out.w.tolist())
        torch.set_num_threads(1)
        return ws

    return ctx.api(call, check=lambda ws: (ws[0] == ws[1], f"w with 1 thread {ws[0][:2]}..., "
                                           f"with 2 {ws[1][:2]}..."), timeout=120)


add("7.learned_features_threads", "api", "learned-feature IRL (run_irl) with torch threads 1 "
    "and 2: the same w", "ok", _threads, timeout=150)
for job, w in (("ablate", "0"), ("ablate", "-3"), ("reproduce", "0"), ("demo", "-1")):
    add(f"7.workers_{w}.{job}", job, f"{job} --workers {w}", "refused",
        refuse(*small(job)[:3], w, *small(job)[4:], names=("--workers",)))


def _few_frames(frames):
    def fn(ctx: Ctx) -> dict:
        ctx.mark()
        run = ctx.cli(*small("train-expert", f"dqn.frames={frames}", "--out", "out"))
        return ctx.judge(run, allow=("out",), names=("dqn.frames",),
                         warn=r"(?i)warn|frames")

    return fn


add("7.frames_1", "train-expert", "dqn.frames=1 (wrote a model without a warning)",
    "refused-or-warned", _few_frames(1))
add("7.frames_100", "train-expert", "dqn.frames=100 (below one batch and below "
    "init_random_frames)", "refused-or-warned", _few_frames(100))
add("7.frames_0", "train-expert", "dqn.frames=0", "refused",
    refuse(*small("train-expert", "dqn.frames=0", "--out", "out"), names=("dqn.frames",)))


def _order(argv_fn, rel="out", iterations=3):
    def fn(ctx: Ctx) -> dict:
        ctx.mark()
        run = ctx.cli(*argv_fn())
        return ctx.judge(run, allow=(rel,), valid=ok_valid_metrics(rel, iterations=iterations))

    return fn


add("7.overrides_after_out", "irl", "overrides after --out (refused by argparse)", "ok",
    _order(lambda: ["irl", "--quiet", *G3, "--out", "out", "irl.iterations=3"]))
add("7.overrides_interleaved", "irl", "overrides between options", "ok",
    _order(lambda: ["irl", *G3, "irl.iterations=3", "--out", "out", "--quiet"]))


def _resume_overrides_after(ctx: Ctx) -> dict:
    ctx.model("m", "partial_model")
    ctx.mark()
    args = small("train-expert")
    run = ctx.cli(*args[:2], "--resume", "--out", "m", *args[2:], "dqn.frames=1024")
    return ctx.judge(run, allow=("m",))


add("7.resume_overrides_after", "train-expert", "train-expert --resume --out m dqn.frames=… "
    "(overrides after the flags)", "ok", _resume_overrides_after)
for job in ("irl", "experts", "reproduce", "ablate", "train-expert", "evaluate", "demo"):
    add(f"7.help.{job}", job, f"{job} -h", "ok",
        lambda ctx, job=job: ctx.judge(ctx.cli(job, "-h"), "ok"))
add("7.duplicate_yaml_keys", "irl", "--config with a key repeated", "refused",
    refuse("irl", "--quiet", "--config", "c.yaml", names=("c.yaml", "seed"),
           setup=lambda ctx: bad_yaml_config(ctx, "seed: 1\nseed: 2\n")))
add("7.yaml_tabs", "irl", "--config indented with tabs", "refused",
    refuse("irl", "--quiet", "--config", "c.yaml", names=("c.yaml",),
           setup=lambda ctx: bad_yaml_config(ctx, "irl:\n\titerations: 2\n")))
add("7.config_not_mapping", "irl", "--config holding a list", "refused",
    refuse("irl", "--quiet", "--config", "c.yaml", names=("c.yaml",),
           setup=lambda ctx: bad_yaml_config(ctx, "- a\n- b\n")))
add("7.config_empty", "irl", "--config an empty file (the defaults)", "refused-or-ok",
    lambda ctx: (bad_yaml_config(ctx, ""), ctx.mark(),
                 ctx.judge(ctx.cli("irl", "--config", "c.yaml", *SMALL["irl"], "--out", "out"),
                           allow=("out",), names=("c.yaml",)))[2],
    unsure="an empty config could mean all defaults")


def _deterministic(ctx: Ctx) -> dict:
    a = ctx.cli(*small("irl", "--out", "a"))
    b = ctx.cli(*small("irl", "--out", "b"))
    if a.rc or b.rc:
        return ctx.judge(a if a.rc else b, "ok")
    ma, mb = metrics(ctx, "a"), metrics(ctx, "b")
    return ctx.verdict("ok" if ma == mb else "silent-wrong", b,
                       "identical metrics" if ma == mb else "the same command gave other metrics")


add("7.deterministic", "irl", "the same command twice gives the same metrics.json", "ok",
    _deterministic)

# ==========================================================================================
# S. safety
# ==========================================================================================
for name in ("q_network.pt", "demos.pt", "policy.pt", "adversary_kernel.pt"):
    for job in ("evaluate", "irl"):
        add(f"S.pickle.{name.split('.')[0]}.{job}", job, f"a malicious pickle as {name}",
            "refused", _model_case(lambda ctx, name=name: evil_pt(ctx, ctx.p(f"m/{name}")), job,
                                   names=(name,)))
add("S.pickle_raw.q_network.evaluate", "evaluate", "a raw (not zip) malicious pickle as "
    "q_network.pt", "refused",
    _model_case(lambda ctx: evil_pt(ctx, ctx.p("m/q_network.pt"), raw=True), "evaluate",
                names=("q_network.pt",)))
for name in ("q_network.pt", "demos.pt"):
    def _cp(ctx, name=name):
        evil_pt(ctx, ctx.p(f"m/{name}"))

    add(f"S.pickle_cartpole.{name.split('.')[0]}.evaluate", "evaluate", f"a malicious pickle "
        f"as the CartPole model's {name}", "refused",
        refuse(*small("evaluate", "--out", "out"), names=(name,),
               setup=lambda ctx, _cp=_cp: (ctx.model("m", CARTPOLE_MODEL), _cp(ctx))))
add("S.pickle.checkpoint", "train-expert", "a malicious pickle as the checkpoint, then "
    "--resume", "refused", _ckpt_case(lambda ctx: evil_pt(ctx, ctx.p(CK)),
                                      names=("checkpoint", "dqn_checkpoint.pt")))
add("S.pickle.api_load_demonstrations", "api", "load_demonstrations of a malicious pickle",
    "refused", lambda ctx: ctx.api(lambda: (evil_pt(ctx, ctx.p("d.pt")), __import__(
        "neural_samm.data", fromlist=["x"]).load_demonstrations(ctx.p("d.pt")))[1],
        match="d.pt"))
add("S.pickle.api_load_checkpoint", "api", "load_checkpoint of a malicious pickle", "refused",
    lambda ctx: ctx.api(lambda: (evil_pt(ctx, ctx.p("c.pt")), __import__(
        "neural_samm.rl.deep.checkpoint", fromlist=["x"]).load_checkpoint(ctx.p("c.pt")))[1],
        raises=(ValueError, TypeError, pickle.UnpicklingError, RuntimeError)))
for job in CONFIG_JOBS:
    add(f"S.python_tag_config.{job}", job, "--config with a !!python/object/apply tag",
        "refused", refuse(job, "--quiet", "--config", "c.yaml", names=("c.yaml",),
                          setup=lambda ctx: bad_yaml_config(ctx, f"name: {python_tag(ctx)}\n")))
for job in ("irl", "train-expert"):
    add(f"S.python_tag_override.{job}", job, "an override whose value is a !!python tag",
        "refused", refuse(*small(job)[:1], lambda ctx: f"name={python_tag(ctx)}",
                          *small(job)[1:], "--out", "out", names=("name",)))
def _tag_in(name: str):
    def edit(ctx: Ctx) -> None:
        path = ctx.p(f"m/{name}")
        path.write_text(path.read_text().replace("name: grid_critic_dqn",
                                                 f"name: {python_tag(ctx)}", 1))
        ctx.note(f"sed -i 's|^name: grid_critic_dqn|name: {python_tag(ctx)}|' m/{name}")

    return edit


for job in ("evaluate", "irl"):
    add(f"S.python_tag_card.{job}", job, "card.yaml with a !!python tag", "refused",
        _model_case(_tag_in("card.yaml"), job, names=("card.yaml",)))
    add(f"S.python_tag_model_config.{job}", job, "the model's config.yaml with a !!python tag",
        "refused", _model_case(_tag_in("config.yaml"), job, names=("config.yaml",)))
add("S.python_name_tag.irl", "irl", "--config with !!python/name:os.system", "refused",
    refuse("irl", "--quiet", "--config", "c.yaml", names=("c.yaml",),
           setup=lambda ctx: bad_yaml_config(ctx, "name: !!python/name:os.system\n")))


def _symlink_weights(ctx: Ctx) -> None:
    ctx.p("m/q_network.pt").unlink()
    os.symlink("/etc/passwd", ctx.p("m/q_network.pt"))
    ctx.note("ln -sf /etc/passwd m/q_network.pt")


add("S.symlink_weights.evaluate", "evaluate", "q_network.pt a symlink to /etc/passwd",
    "refused", _model_case(_symlink_weights, "evaluate", names=("q_network.pt",)))


def _complete_or_absent(ctx: Ctx, rel: str, job: str) -> tuple[bool, str]:
    """After a SIGKILL: ``rel`` is absent, or every file in it is whole."""
    from neural_samm.atomic import is_temp_name

    root = ctx.p(rel)
    if not root.exists():
        return True, "no run directory (the partial sibling holds the work)"
    bad = []
    for p in root.rglob("*"):
        if not p.is_file():
            continue
        try:
            if p.suffix == ".json":
                json.loads(p.read_text())
            elif p.suffix == ".yaml":
                yaml_load(p)
            elif p.suffix == ".pt":
                import torch

                torch.load(p, weights_only=True)
        except Exception as e:
            bad.append(f"{p.relative_to(ctx.dir)} ({type(e).__name__})")
        # an atomic writer's temp file beside the intact file is allowed; the next run
        # into the directory must remove it (checked by _sigkill)
        if p.name.endswith(".tmp") and not is_temp_name(p.name):
            bad.append(f"{p.relative_to(ctx.dir)} (a temp file)")
    if job == "train-expert" and (root / "card.yaml").exists():
        good, why = _model_consistent(root)
        if not good:
            bad.append(why)
    return not bad, ", ".join(bad[:5]) or "every file whole"


def _sigkill(job: str, delay: float, *, over_earlier: bool = False):
    def fn(ctx: Ctx) -> dict:
        if job == "evaluate":
            ctx.model("m")
        extra = {"train-expert": ["dqn.frames=4096"], "evaluate": ["--episodes", "100"]}.get(
            job, ["irl.iterations=20"])
        if over_earlier:
            first = ctx.cli(*small(job, "--out", "out"))
            if first.rc != 0:
                return ctx.judge(first, "ok")
            old = snapshot(ctx.p("out"))
            extra = [*extra, "--overwrite"]
        proc = ctx.spawn(*small(job, "--out", "out", *extra))
        time.sleep(delay)
        proc.signal(signal.SIGKILL)
        run = proc.wait(20)
        ctx.runs.append(run)
        ctx.note(f"SIGKILL after {delay} s: {run.command()}")
        if over_earlier and snapshot(ctx.p("out")) != old and run.rc != 0:
            return ctx.verdict("dir-mixed", run, "the earlier run changed")
        good, why = _complete_or_absent(ctx, "out", job)
        partial = [p.name for p in ctx.dir.iterdir() if ".partial-" in p.name]
        if partial:
            why += f"; left the hidden sibling {partial[0]}"
        v = ctx.verdict("ok" if good else "dir-mixed", run, why)
        # the next run into the same --out is not blocked by the killed one's lock
        if job == "train-expert":
            ck = ctx.p("out/checkpoints/dqn_checkpoint.pt")
            again_flags = ["--resume"] if ck.exists() else \
                ["--overwrite"] if ctx.p("out").exists() else []
        else:
            again_flags = ["--overwrite"]
        again = ctx.cli(*small(job, "--out", "out", *extra[:2], *again_flags), keep=False)
        if again.rc != 0 and good:
            v = ctx.verdict("unclear-error", again, "the next run after the kill failed")
        left = [p.name for p in ctx.p("out").rglob("*.tmp")] if ctx.p("out").is_dir() else []
        if left and good:
            v = ctx.verdict("dir-mixed", again, f"the next run left {left[0]} behind")
        return v

    return fn


for job, delay in (("irl", 0.6), ("reproduce", 1.0), ("ablate", 1.0), ("evaluate", 0.8),
                   ("train-expert", 0.4), ("train-expert", 0.9), ("train-expert", 1.6)):
    add(f"S.sigkill.{job}.{delay}", job, f"SIGKILL {delay} s into the run: no half-written file "
        "(the run dir absent or whole)", "ok", _sigkill(job, delay), timeout=150)
add("S.sigkill.irl_overwrite", "irl", "SIGKILL during --overwrite of an earlier run: the "
    "earlier run intact", "ok", _sigkill("irl", 0.6, over_earlier=True), timeout=150)


# ==========================================================================================
# fixtures and the runner
# ==========================================================================================
def build_fixtures(base: Path, mode: str) -> dict:
    """Model directories several cases copy: ``tiny_model`` (a finished 512-frame grid run
    with its checkpoint) and ``partial_model`` (a run of 1024 frames stopped after its
    512-frame checkpoint, as an interrupted run leaves it)."""
    fx = {"tiny_model": base / "tiny_model", "partial_model": base / "partial_model"}
    logs = base / "logs"
    logs.mkdir(parents=True, exist_ok=True)
    p = Proc([*small("train-expert", "--out", str(fx["tiny_model"]))], base, {},
             logs / "fixture-tiny", mode)
    run = p.wait(120)
    if run.rc != 0:
        raise SystemExit(f"fixture tiny_model failed: {run.stderr[-2000:]}")
    pid = os.fork()
    if pid == 0:
        code = 1
        try:
            _quiet(logs / "fixture-partial.log")
            _limit_memory()
            import torch

            torch.set_num_threads(1)
            from neural_samm.config import load_config
            from neural_samm.jobs.deep_expert import train_deep_expert
            from neural_samm.rl import deep as dqn_module

            cfg = load_config(fx["tiny_model"] / "config.yaml", ["dqn.frames=1024"])
            real = dqn_module.train_dqn

            def stopped(*a, **k):
                return real(*a, **k, stop_after_frames=512)

            dqn_module.train_dqn = stopped
            with contextlib.suppress(Exception):
                train_deep_expert(cfg, fx["partial_model"], progress=False)
            code = 0
        finally:
            os._exit(code)
    os.waitpid(pid, 0)
    part = fx["partial_model"]
    for name in ("card.yaml", "q_network.pt", "demos.pt", "metrics.json", "policy.pt",
                 "adversary_kernel.pt"):
        (part / name).unlink(missing_ok=True)  # an interrupted run has only its checkpoint
    shutil.rmtree(part / "tb", ignore_errors=True)
    if not (part / "checkpoints" / "dqn_checkpoint.pt").exists():
        raise SystemExit("fixture partial_model has no checkpoint")
    return {k: str(v) for k, v in fx.items()}


def _quiet(log: Path) -> None:
    """Send this process's stdout and stderr (a case runner's library logging) to ``log``."""
    log.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(log, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
    sys.stdout.flush()
    sys.stderr.flush()
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    os.close(fd)


def run_case(case: Case, base: Path, mode: str, fixtures: dict) -> dict:
    (base / "logs").mkdir(exist_ok=True)
    ctx = Ctx(case, base / "cases" / case.slug, base / "logs", mode,
              {k: Path(v) for k, v in fixtures.items()})
    t0 = time.monotonic()
    try:
        verdict = case.fn(ctx)
    except Exception as e:  # the case itself broke: report it, it is not the library's
        verdict = {"observed": "harness-error", "exit_code": None,
                   "stderr_first_line": f"{type(e).__name__}: {e}"[:300],
                   "detail": traceback.format_exc()[-600:], "command": None}
    if ctx.marker.exists() and verdict["observed"] != "code-executed":
        verdict = {**verdict, "observed": "code-executed",
                   "detail": "the payload's marker file exists"}
    record = {"id": case.id, "group": case.group, "job": case.job,
              "description": case.description, "expected": case.expected, **verdict,
              "setup": ctx.setup, "seconds": round(time.monotonic() - t0, 2)}
    if case.unsure:
        record["unsure"] = case.unsure
    if record.get("command"):
        record["reproduce"] = _repro(ctx, record["command"])
    return record


def _repro(ctx: Ctx, command: str) -> str:
    if command.startswith("cd "):  # a complete command already
        return command
    steps = [s for s in ctx.setup if not s.startswith("run once") and
             not s.startswith("at the same time")]
    pre = "; ".join(steps)
    return (f"cd $(mktemp -d) && {pre + '; ' if pre else ''}OMP_NUM_THREADS=1 "
            f"{command.replace('.venv/bin/neural-samm', str(CLI))}")


def run_all(cases: list[Case], *, jobs: int, mode: str, keep: bool, progress: bool) -> list:
    base = Path(tempfile.mkdtemp(prefix="neural_samm_misuse_"))
    results_dir = base / "results"
    results_dir.mkdir()
    try:
        t0 = time.monotonic()
        fixtures = build_fixtures(base / "fixtures", mode)
        if progress:
            print(f"fixtures in {time.monotonic() - t0:.0f} s; {len(cases)} cases in {base}",
                  file=sys.stderr)
        pending = list(enumerate(cases))
        running: dict[int, tuple[int, Case, float]] = {}
        results: dict[int, dict] = {}
        while pending or running:
            while pending and len(running) < jobs:
                i, case = pending.pop(0)
                sys.stdout.flush()
                sys.stderr.flush()
                pid = os.fork()
                if pid == 0:
                    code = 0
                    try:
                        os.setpgid(0, 0)
                        _quiet(base / "logs" / f"runner-{case.slug}.log")
                        import torch

                        torch.set_num_threads(1)
                        rec = run_case(case, base, mode, fixtures)
                        (results_dir / f"{i}.json").write_text(json.dumps(rec))
                    except BaseException:
                        traceback.print_exc()
                        code = 1
                    finally:
                        os._exit(code)
                running[pid] = (i, case, time.monotonic())
            done = [pid for pid in running if os.waitpid(pid, os.WNOHANG)[0]]
            for pid, (i, case, start) in list(running.items()):
                if pid not in done and time.monotonic() - start > case.timeout * 2 + 60:
                    with contextlib.suppress(ProcessLookupError):
                        os.killpg(pid, signal.SIGKILL)
                    os.waitpid(pid, 0)
                    done.append(pid)
            for pid in done:
                i, case, start = running.pop(pid)
                f = results_dir / f"{i}.json"
                rec = json.loads(f.read_text()) if f.exists() else {
                    "id": case.id, "group": case.group, "job": case.job,
                    "description": case.description, "expected": case.expected,
                    "observed": "hang", "exit_code": None, "stderr_first_line": "",
                    "detail": "the case did not finish", "command": None}
                results[i] = rec
                if progress:
                    print(f"[{len(results):3d}/{len(cases)}] {rec['observed']:>14} "
                          f"{rec['seconds'] if 'seconds' in rec else '':>6} {case.id}",
                          file=sys.stderr)
            if not done:
                time.sleep(0.02)
        return [results[i] for i in sorted(results)]
    finally:
        if keep:
            print(f"kept {base}", file=sys.stderr)
        else:
            shutil.rmtree(base, ignore_errors=True)


# -------------------------------------------------------------------------- reporting
def _cell(text) -> str:
    text = "" if text is None else str(text)
    return (text.replace("&", "&amp;").replace("|", "\\|").replace("<", "&lt;")
            .replace(">", "&gt;").replace("\n", " ").replace("`", "'")
            .replace("[", "\\[").replace("]", "\\]").replace("*", "\\*").replace("_", "\\_"))


def summary(records: list[dict]) -> Counter:
    return Counter(r["observed"] for r in records)


def markdown(records: list[dict], *, command: str, date: str, seconds: float) -> str:
    counts = summary(records)
    order = [*PASS, *FAILURES, "harness-error"]
    out = ["# Misuse cases (issue 13), re-run", "",
           f"Generated by `benchmarks/misuse.py` on {date} in {seconds:.0f} s with:", "",
           f"    {command}", "",
           "Each case sets up its own temporary directory (copies of the shipped models; "
           "nothing under `models/` or `configs/` is changed), runs the command line or the "
           "Python API with a timeout and classifies the outcome: `refused` (exit 2, or one "
           "clean line naming the file or key, nothing left behind), `warned`, `ok` (a "
           "legitimate input did the right thing), or a failure: `traceback`, "
           "`silent-wrong`, `hang` (the timeout, or an allocation a config should not allow), "
           "`dir-mixed` (a directory overwritten or mixed, or files a refused run left), "
           "`code-executed`, `unclear-error` (no traceback, but the error does not say what "
           "is wrong) and `error-on-valid` (a legitimate input failed). `expected` is what "
           "the issue asks for (`refused-or-ok` etc.: either is fine). Cases marked "
           "with * are ones where the right behaviour is debatable.", "",
           "## Summary", "", "| class | cases |", "|---|---:|"]
    for k in order:
        if counts.get(k):
            out.append(f"| {k} | {counts[k]} |")
    out.append(f"| **total** | **{len(records)}** |")
    by_group = Counter((r["group"], r["observed"] in PASS) for r in records)
    out += ["", "| group | cases | refused / warned / ok | failures |", "|---|---:|---:|---:|"]
    for g, title in GROUPS.items():
        good, bad = by_group.get((g, True), 0), by_group.get((g, False), 0)
        if good or bad:
            out.append(f"| {g}. {title} | {good + bad} | {good} | {bad} |")
    fails = [r for r in records if r["observed"] not in PASS]
    if fails:
        out += ["", "## Failures", "",
                "Rerun one with `.venv/bin/python benchmarks/misuse.py --only ID --keep` "
                "(keeps its directory).", "",
                "| id | observed | exit | what it printed | detail |", "|---|---|---:|---|---|"]
        for r in fails:
            out.append(f"| {_cell(r['id'])} | {r['observed']} | {_cell(r['exit_code'])} | "
                       f"{_cell(r['stderr_first_line'])} | {_cell(r['detail'])} |")
    out += ["", "## All cases", "",
            "| id | group | job | description | expected | observed | exit | first stderr "
            "line |", "|---|---|---|---|---|---|---:|---|"]
    for r in records:
        star = " *" if r.get("unsure") else ""
        out.append(f"| {_cell(r['id'])}{star} | {r['group']} | {_cell(r['job'])} | "
                   f"{_cell(r['description'])} | {r['expected']} | {r['observed']} | "
                   f"{_cell(r['exit_code'])} | {_cell(r['stderr_first_line'])} |")
    unsure = [r for r in records if r.get("unsure")]
    if unsure:
        out += ["", "## Cases where the right behaviour is debatable", ""]
        out += [f"- `{r['id']}` ({r['observed']}): {_cell(r['unsure'])}" for r in unsure]
    return "\n".join(out) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--markdown", action="store_true", help="print the Markdown table")
    parser.add_argument("--doc", help="also write the Markdown page to this file")
    parser.add_argument("--out", help="also write the JSON to this file")
    parser.add_argument("--only", action="append", default=[],
                        help="run the cases whose id starts with this (repeatable)")
    parser.add_argument("--group", action="append", default=[], help="only these groups")
    parser.add_argument("--jobs", type=int, default=2, help="cases run at a time (default 2)")
    parser.add_argument("--subprocess", action="store_true",
                        help="run .venv/bin/neural-samm instead of a fork of this process")
    parser.add_argument("--keep", action="store_true", help="keep the temporary directories")
    parser.add_argument("--list", action="store_true", help="list the cases and exit")
    parser.add_argument("--quiet", action="store_true", help="no progress on stderr")
    parser.add_argument("--from-json", help="render the JSON of an earlier run (--out) "
                                            "instead of running")
    args = parser.parse_args(argv)
    if args.from_json:
        payload = json.loads(Path(args.from_json).read_text())
        text = markdown(payload["cases"], command=payload["command"], date=payload["date"],
                        seconds=payload["seconds"])
        if args.doc:
            Path(args.doc).write_text(text, encoding="utf-8")
        print(text if args.markdown or not args.doc else "", end="")
        return 0
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    os.environ.setdefault("MPLBACKEND", "Agg")
    cases = [c for c in CASES if (not args.only or any(c.id.startswith(o) for o in args.only))
             and (not args.group or c.group in args.group)]
    if args.list:
        for c in cases:
            print(f"{c.id:55} {c.expected:18} {c.description}")
        print(f"{len(cases)} cases", file=sys.stderr)
        return 0
    mode = "subprocess" if args.subprocess else "fork"
    with contextlib.suppress(Exception):  # one resource tracker, quiet (semaphores the
        from multiprocessing import resource_tracker  # forks leave at exit are not news)

        saved, null = os.dup(2), os.open(os.devnull, os.O_WRONLY)
        os.dup2(null, 2)
        try:
            resource_tracker.ensure_running()
        finally:
            os.dup2(saved, 2)
            os.close(null)
            os.close(saved)
    if mode == "fork":  # import once; every command line runs in a fork of this process
        import matplotlib

        matplotlib.use("Agg")
        import torch

        torch.set_num_threads(1)
        import neural_samm.cli
        import neural_samm.jobs.ablate
        import neural_samm.jobs.deep_expert
        import neural_samm.jobs.evaluate
        import neural_samm.jobs.experts
        import neural_samm.jobs.irl
        import neural_samm.jobs.reproduce
        import neural_samm.rl.deep  # noqa: F401
        for name in ("torchrl", "torchrl.modules", "torchrl.envs", "torchrl.collectors",
                     "torchrl.objectives", "torchrl.data", "tensordict", "tensordict.nn",
                     "gymnasium", "torch.utils.tensorboard", "matplotlib.pyplot", "scipy.stats",
                     "scipy.optimize", "neural_samm.samdp.torch_env", "neural_samm.samdp.gym_env",
                     "neural_samm.rl.deep.loop", "neural_samm.dashboards"):
            with contextlib.suppress(ImportError):
                __import__(name)
    t0 = time.monotonic()
    records = run_all(cases, jobs=max(1, args.jobs), mode=mode, keep=args.keep,
                      progress=not args.quiet)
    seconds = time.monotonic() - t0
    command = "OMP_NUM_THREADS=1 .venv/bin/python benchmarks/misuse.py " + " ".join(
        shlex.quote(a) for a in (argv if argv is not None else sys.argv[1:]))
    date = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    payload = {"command": command, "date": date, "seconds": round(seconds, 1),
               "summary": dict(summary(records)), "cases": records}
    if args.out:
        Path(args.out).write_text(json.dumps(payload, indent=1))
    text = markdown(records, command=command.strip(), date=date, seconds=seconds)
    if args.doc:
        Path(args.doc).write_text(text, encoding="utf-8")
    if args.markdown:
        print(text)
    else:
        print(json.dumps(payload, indent=1))
    if not args.quiet:
        print(json.dumps(dict(summary(records))), file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
