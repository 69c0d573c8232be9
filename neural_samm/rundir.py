"""Run and model directories a command line job may write: never mixed, never half-written.

:func:`claimed_run_dir` is what every ``neural-samm`` job writes through:

- ``--out`` must name a directory (not a file, not under a file, not the empty string);
  without it the directory is ``runs/<name>``, and ``name`` must be a plain name (no ``/``,
  ``..``).
- ``--out`` is never the current directory or one of its parents (a run replaces or removes
  its directory as a whole), never equal to, inside or around a model directory the job
  reads (``reads``: ``irl``'s ``demos.source``, ``evaluate``'s ``--model``), and never a
  directory that holds the job's own ``--config``.
- A directory that already holds files is refused unless the job resumes it
  (``train-expert --resume``, which works in place) or ``--overwrite`` is given, and
  ``--overwrite`` replaces only a directory that :func:`looks_like_a_run`: empty, or holding
  a run's record (``config.yaml`` or ``evaluation.json``) and nothing but what the jobs
  write (:data:`RUN_ENTRIES`).
- A lock file beside it (``OUT.lock``, created exclusively) refuses a second run into the
  same directory while one is running.
- A new run writes into a temporary sibling (``.OUT.partial-XXXX``) that is renamed onto
  ``OUT`` only when the job succeeds; a run that fails or is interrupted leaves neither the
  sibling nor a changed ``OUT`` behind (an overwritten run is replaced only on success).
  A resumable job (``train-expert``) works in ``OUT`` itself; ``--overwrite`` keeps the
  earlier run aside until the new one succeeds or writes its first checkpoint, and puts it
  back if the new run fails or is interrupted before (:func:`_in_place`).

Every refusal happens before anything is created. Why hand-written: the standard library has
the pieces (``os.open(O_EXCL)``, ``os.replace``, ``tempfile.mkdtemp``) but no "commit a
directory on success" helper.
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import tempfile
import time
from collections.abc import Iterator, Sequence
from pathlib import Path

from .atomic import TEMP_GLOB, is_temp_name
from .config import ConfigError

__all__ = ["NAME_PATTERN", "RUN_ENTRIES", "RUN_RECORDS", "NotCommitted", "check_name",
           "claimed_run_dir", "looks_like_a_run"]

#: what ``name`` (the default run directory ``runs/<name>``) may be
NAME_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.+-]{0,127}")
#: every file and folder a neural-samm job writes at the top of its run or model directory
#: (irl, reproduce, ablate, train-expert, evaluate); ``--overwrite`` removes nothing else
RUN_ENTRIES = frozenset({
    "config.yaml", "metrics.json", "history.json", "tb", "summary.json",
    "summary_sampled.json", "summary.csv", "cells.json", "cells.partial.jsonl",
    "failures.json", "results.md", "figures", "encoders", "card.yaml", "q_network.pt",
    "demos.pt", "policy.pt", "adversary_kernel.pt", "checkpoints", "evaluation.json",
    "robustness.png"})
#: the record one of which every run holds: config.yaml (written first by every job that
#: takes a config), evaluation.json (evaluate's)
RUN_RECORDS = ("config.yaml", "evaluation.json")


def check_name(name: str, source: str = "config") -> str:
    """``name`` if it is a plain directory name, else a :class:`ConfigError`."""
    if not NAME_PATTERN.fullmatch(name) or ".." in name:
        raise ConfigError([f"name: {name!r} is not a plain name (letters, digits, _ . + -, "
                           "at most 128, no path separators); pass --out to choose a "
                           "directory"], source)
    return name


def looks_like_a_run(path: str | os.PathLike) -> bool:
    """Whether ``--overwrite`` may replace the directory ``path``: it is empty, or it holds
    one of :data:`RUN_RECORDS` and nothing but :data:`RUN_ENTRIES` (and the temporary files
    of an interrupted atomic write)."""
    names = {p.name for p in Path(path).iterdir()}
    recorded = any(n == r or (n.startswith(f".{r}.") and is_temp_name(n))
                   for n in names for r in RUN_RECORDS)  # killed while writing it, too
    return not names or (recorded and not _foreign(names))


def _foreign(names: set[str]) -> list[str]:
    return sorted(n for n in names if n not in RUN_ENTRIES and not is_temp_name(n))


def _target(out: str | None, name: str) -> Path:
    if out is None:
        return Path("runs") / check_name(name)
    if not out.strip():
        raise ConfigError(["--out: an empty path; give a directory, or leave --out out for "
                           f"runs/{name}"], "command line")
    return Path(out)


def _within(inner: str | os.PathLike, outer: str | os.PathLike) -> bool:
    """``inner`` is ``outer`` or lies inside it (symbolic links resolved)."""
    inner, outer = os.path.realpath(inner), os.path.realpath(outer)
    return inner == outer or inner.startswith(outer.rstrip(os.sep) + os.sep)


def _refuse(target: Path, why: str) -> ConfigError:
    return ConfigError([f"--out {target}: {why}"], "command line")


def _check_place(target: Path, reads: Sequence[str | os.PathLike],
                 config: str | os.PathLike | None) -> None:
    """Refuse an ``--out`` that is not a directory of its own (module docs)."""
    if target.is_symlink() and not target.exists():  # the commit would replace the link
        raise _refuse(target, f"is a symbolic link to {os.readlink(target)}, which does not "
                              "exist; give a directory (or create the link's target)")
    if target.exists() and not target.is_dir():
        raise _refuse(target, "is a file, not a directory")
    above = next((p for p in target.parents if p.exists()), None)
    if above is not None and not above.is_dir():
        raise _refuse(target, f"{above} is a file, not a directory")
    if _within(Path.cwd(), target):
        where = "is the current directory" if _within(target, Path.cwd()) else \
            "holds the current directory"
        raise _refuse(target, f"{where}; a run replaces its directory as a whole: give a "
                              "directory of its own (e.g. --out run)")
    for model in reads:
        if _within(target, model) or _within(model, target):
            where = ("is" if _within(model, target) else "lies inside") \
                if _within(target, model) else "holds"
            raise _refuse(target, f"{where} the model directory {model} this job reads; a "
                                  "job never writes where it reads: choose another --out")
    if config is not None and _within(config, target):
        raise _refuse(target, f"holds this run's --config {config}; choose another --out")


@contextlib.contextmanager
def claimed_run_dir(out: str | None, name: str, *, overwrite: bool = False,
                    resume: bool | None = None, keep: str | None = None,
                    reads: Sequence[str | os.PathLike] = (),
                    config: str | os.PathLike | None = None) -> Iterator[Path]:
    """Yield the directory the job writes (see the module docs); on success it is ``OUT``.

    Args:
        out: ``--out`` (``None``: ``runs/<name>``).
        name: the experiment's ``name``.
        overwrite: replace an earlier run in ``OUT`` (on success only).
        resume: ``None`` for a job that cannot resume; else whether it continues ``OUT``.
            A resumable job works in ``OUT`` itself (its checkpoints must survive an
            interruption); ``--overwrite`` then keeps the earlier run aside until the new
            one succeeds or checkpoints (:func:`_in_place`).
        keep: for a resumable job, the file whose presence keeps a failed or interrupted
            new run's directory for ``--resume`` (its checkpoint); without it the
            directory is removed.
        reads: the model directories the job reads (``OUT`` may not be, lie in or hold one).
        config: the job's ``--config`` file (``OUT`` may not hold it).

    Raises:
        ConfigError: ``OUT`` is a file or under one, the current directory or a parent of
            it, a model directory the job reads (or inside or around one), holds the
            config, holds an earlier run (without ``overwrite`` or ``resume``) or, with
            ``overwrite``, something that is not a run; is being written by another run,
            or cannot be created.
    """
    target = _target(out, name)
    _check_place(target, reads, config)
    earlier = target.is_dir() and any(target.iterdir())
    if earlier and not resume and not looks_like_a_run(target):
        foreign = _foreign({p.name for p in target.iterdir()})
        what = f"holds {', '.join(foreign[:5])}, which no neural-samm job writes" if foreign \
            else f"holds no {' or '.join(RUN_RECORDS)}"
        raise _refuse(target, f"{what}: not an earlier run that --overwrite may replace; "
                              "choose another --out")
    if earlier and not (overwrite or resume):
        hint = " or --resume to continue it" if resume is not None else ""
        raise _refuse(target, f"holds an earlier run; pass --overwrite to replace it{hint}")
    where = Path(os.path.abspath(target))  # "a/b/.." named by what it is
    parent = where.parent
    lock = parent / f"{where.name}.lock"
    created = [p for p in (parent, *parent.parents) if not p.exists()]  # deepest first
    try:
        parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise _refuse(target, f"cannot be created ({e.strerror})") from None
    try:
        yield from _locked(target, where, lock, resume=resume, earlier=earlier, keep=keep)
    except BaseException:
        for p in created:  # a refused or failed run leaves no directory it made
            with contextlib.suppress(OSError):
                p.rmdir()  # only if empty
        raise


def _locked(target: Path, where: Path, lock: Path, *, resume: bool | None, earlier: bool,
            keep: str | None) -> Iterator[Path]:
    """The part of :func:`claimed_run_dir` under the lock file."""
    parent = where.parent
    try:
        fd = _lock(lock)
    except FileExistsError:
        raise _refuse(target, f"another run is writing it (lock file {lock}; delete it if "
                              "no run is)") from None
    except OSError as e:
        raise _refuse(target, f"cannot be created ({e.strerror})") from None
    try:
        os.write(fd, f"{os.getpid()}\n".encode())
        os.close(fd)
        _clean_leftovers(where)
        if resume is not None:
            yield from _in_place(target, where, earlier=earlier, resume=resume, keep=keep)
            return
        work = Path(tempfile.mkdtemp(prefix=f".{where.name}.partial-", dir=parent))
        try:
            yield work
        except NotCommitted as exc:
            if not earlier:  # nothing to keep: the run stands, and the signal ends here
                _commit(work, where)
                return
            exc.kept = work.with_name(work.name.replace(".partial-", ".failed-", 1))
            os.replace(work, exc.kept)  # kept beside the earlier run, under another name
            raise
        except BaseException:
            _remove(work)
            raise
        _commit(work, where)
    finally:
        lock.unlink(missing_ok=True)


class NotCommitted(Exception):
    """Raised inside :func:`claimed_run_dir` by a job whose finished run must not replace
    an earlier one (``ablate`` with failed cells): with an earlier run in ``OUT`` (so
    ``--overwrite``) the new run is kept beside it as ``.OUT.failed-XXXX`` (its path in
    ``kept``) and the exception goes on to the caller; without one the run is committed as
    usual and the exception ends in the claim."""

    kept: Path | None = None


def _clean_leftovers(where: Path) -> None:
    """Remove the temporary files of atomic writes that a SIGKILL interrupted inside
    ``where`` (``.FILE.*.tmp``, :func:`neural_samm.atomic.atomic_write`: a resumable job's
    checkpoint being replaced); the caller holds the lock, so no writer runs. A killed run's
    ``.NAME.partial-*`` sibling is kept: it holds what the run finished (an ablation's
    ``cells.partial.jsonl``), for the user to recover or delete."""
    if where.is_dir():
        for leftover in where.rglob(TEMP_GLOB):
            leftover.unlink(missing_ok=True)


def _lock(lock: Path) -> int:
    """Create ``lock`` exclusively; a lock left by a process that no longer runs (killed
    with SIGKILL) is taken over once."""
    try:
        return os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
    except FileExistsError:
        try:
            pid = int(lock.read_text().split()[0])
            os.kill(pid, 0)
        except ProcessLookupError:
            lock.unlink(missing_ok=True)  # its writer is gone
            return os.open(lock, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        except (OSError, ValueError, IndexError):
            pass
        raise


def _in_place(target: Path, where: Path, *, earlier: bool, resume: bool, keep: str | None):
    """A resumable job's run in ``OUT`` itself (``where``, ``target`` as the user named
    it). ``--overwrite`` (an earlier run, no resume) moves the earlier run aside
    (``.OUT.old-XXXX/run``) and starts from an empty ``OUT``; the earlier run is deleted once
    the new one succeeds or has written ``keep`` (its checkpoint: from then on the new run
    can be resumed and stands for it), and put back when the new run fails or is
    interrupted before that (a refused config included): by two renames first (the failed
    run out, the earlier one in), the removals after, so that a second interrupt during the
    removal cannot leave the earlier run hidden."""
    continuing = earlier and resume
    aside = None
    if earlier and not resume:
        aside = Path(tempfile.mkdtemp(prefix=f".{where.name}.old-", dir=where.parent))
        try:
            os.replace(where, aside / "run")
        except OSError as e:  # a mount point, a busy directory: nothing was moved
            shutil.rmtree(aside, ignore_errors=True)
            raise _refuse(target, f"cannot be replaced ({e.strerror})") from None
    where.mkdir(parents=True, exist_ok=True)
    try:
        yield where
    except BaseException:
        if not continuing and not (keep is not None and (where / keep).exists()):
            if aside is not None:
                os.replace(where, aside / "failed")
                os.replace(aside / "run", where)
            else:
                _remove(where)
        if aside is not None:
            _remove(aside)
        raise
    if aside is not None:
        _remove(aside)


def _remove(path: Path) -> None:
    """Remove a failed run's directory, again if a writer thread (TensorBoard's) was still
    adding a file while it went."""
    for _ in range(5):
        shutil.rmtree(path, ignore_errors=True)
        if not path.exists():
            return
        time.sleep(0.1)


def _commit(work: Path, target: Path) -> None:
    """Put the finished run ``work`` at ``target``, replacing an earlier run there."""
    if not target.exists():
        os.replace(work, target)
        return
    old = Path(tempfile.mkdtemp(prefix=f".{target.name}.old-", dir=target.absolute().parent))
    os.replace(target, old / "run")
    os.replace(work, target)
    shutil.rmtree(old, ignore_errors=True)
