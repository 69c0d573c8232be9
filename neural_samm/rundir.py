"""Run and model directories a command line job may write: never mixed, never half-written.

:func:`claimed_run_dir` is what every ``neural-samm`` job writes through:

- ``--out`` must name a directory (not a file, not the empty string); without it the
  directory is ``runs/<name>``, and ``name`` must be a plain name (no ``/``, ``..``).
- A directory that already holds files is refused unless the job resumes it
  (``train-expert --resume``, which works in place) or ``--overwrite`` is given.
- A lock file beside it (``OUT.lock``, created exclusively) refuses a second run into the
  same directory while one is running.
- A new run writes into a temporary sibling (``.OUT.partial-XXXX``) that is renamed onto
  ``OUT`` only when the job succeeds; a run that fails or is interrupted leaves neither the
  sibling nor a changed ``OUT`` behind (an overwritten run is replaced only on success).

Why hand-written: the standard library has the pieces (``os.open(O_EXCL)``, ``os.replace``,
``tempfile.mkdtemp``) but no "commit a directory on success" helper.
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

from .config import ConfigError

__all__ = ["NAME_PATTERN", "check_name", "claimed_run_dir"]

#: what ``name`` (the default run directory ``runs/<name>``) may be
NAME_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.+-]{0,127}")


def check_name(name: str, source: str = "config") -> str:
    """``name`` if it is a plain directory name, else a :class:`ConfigError`."""
    if not NAME_PATTERN.fullmatch(name) or ".." in name:
        raise ConfigError([f"name: {name!r} is not a plain name (letters, digits, _ . + -, "
                           "at most 128, no path separators); pass --out to choose a "
                           "directory"], source)
    return name


def _target(out: str | None, name: str) -> Path:
    if out is None:
        return Path("runs") / check_name(name)
    if not out.strip():
        raise ConfigError(["--out: an empty path; give a directory, or leave --out out for "
                           f"runs/{name}"], "command line")
    return Path(out)


@contextlib.contextmanager
def claimed_run_dir(out: str | None, name: str, *, overwrite: bool = False,
                    resume: bool | None = None, keep: str | None = None) -> Iterator[Path]:
    """Yield the directory the job writes (see the module docs); on success it is ``OUT``.

    Args:
        out: ``--out`` (``None``: ``runs/<name>``).
        name: the experiment's ``name``.
        overwrite: replace an earlier run in ``OUT`` (on success only).
        resume: ``None`` for a job that cannot resume; else whether it continues ``OUT``.
            A resumable job works in ``OUT`` itself (its checkpoints must survive an
            interruption); ``--overwrite`` then empties ``OUT`` first.
        keep: for a resumable job, the file whose presence keeps a failed or interrupted
            new run's directory for ``--resume`` (its checkpoint); without it the
            directory is removed.

    Raises:
        ConfigError: ``OUT`` is a file, holds an earlier run (without ``overwrite`` or
            ``resume``), is being written by another run, or cannot be created.
    """
    target = _target(out, name)
    if target.exists() and not target.is_dir():
        raise ConfigError([f"--out {target}: is a file, not a directory"], "command line")
    earlier = target.is_dir() and any(target.iterdir())
    if earlier and not (overwrite or resume):
        hint = " or --resume to continue it" if resume is not None else ""
        raise ConfigError([f"--out {target}: holds an earlier run; pass --overwrite to "
                           f"replace it{hint}"], "command line")
    parent = target.absolute().parent
    lock = parent / f"{target.name}.lock"
    try:
        parent.mkdir(parents=True, exist_ok=True)
        fd = _lock(lock)
    except FileExistsError:
        raise ConfigError([f"--out {target}: another run is writing it (lock file {lock}; "
                           "delete it if no run is)"], "command line") from None
    except OSError as e:
        raise ConfigError([f"--out {target}: cannot be created ({e.strerror})"],
                          "command line") from None
    try:
        os.write(fd, f"{os.getpid()}\n".encode())
        os.close(fd)
        if resume is not None:
            yield from _in_place(target, earlier=earlier, resume=resume, keep=keep)
            return
        work = Path(tempfile.mkdtemp(prefix=f".{target.name}.partial-", dir=parent))
        try:
            yield work
        except BaseException:
            _remove(work)
            raise
        _commit(work, target)
    finally:
        lock.unlink(missing_ok=True)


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


def _in_place(target: Path, *, earlier: bool, resume: bool, keep: str | None):
    continuing = earlier and resume
    if earlier and not resume:  # --overwrite of a resumable job: start from an empty OUT
        shutil.rmtree(target)
    target.mkdir(parents=True, exist_ok=True)
    try:
        yield target
    except BaseException:
        if not continuing and not (keep is not None and (target / keep).exists()):
            _remove(target)
        raise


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
