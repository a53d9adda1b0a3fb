"""One process a folder: `with run_lock(run_dir, command):` around everything a command writes there.

The lock is an exclusive `flock` on `<folder>/.lock`, which the operating system releases when the
process ends in any way (SIGKILL included), so a killed command never leaves a stale lock; the
file names the holder's process id and command for the refusal of a second process. Hydra writes
`.hydra/` and the log into a command's run folder before the command's `main` runs: the callback
`LockOnRunStart` takes the lock before that, and `main` goes on holding it (`held`).
"""

from __future__ import annotations

import contextlib
import fcntl
import os
from dataclasses import dataclass
from pathlib import Path

from hydra.experimental.callback import Callback

from marl_api.training.checkpoint import WriteError

LOCK = ".lock"


class RunLocked(RuntimeError):
    """Another live process holds the folder."""


@dataclass
class FolderLock:
    """The lock this process holds on `folder`; `new`: this process made the lock file."""

    folder: Path
    new: bool

    def discard(self) -> None:
        """Remove the lock file if this process made it, for a refused command that leaves nothing."""
        if self.new:
            (self.folder / LOCK).unlink(missing_ok=True)


def holder_of(text: str) -> str:
    """`<command> (process <id>)` from a lock file's text (a process id alone: marl-train wrote it)."""
    words = text.split()
    return f"{words[1] if len(words) > 1 else 'marl-train'} (process {words[0] if words else 'unknown'})"


def locked_by(path: Path) -> str | None:
    """`<command> (process <id>)` of the live process that holds the `flock` of `path`, or None."""
    try:
        descriptor = os.open(path, os.O_RDONLY)
    except OSError:
        return None
    try:
        fcntl.flock(descriptor, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return holder_of(os.pread(descriptor, 256, 0).decode(errors="replace"))
    finally:
        os.close(descriptor)
    return None


@contextlib.contextmanager
def run_lock(run_dir, command: str = "marl-train", elsewhere: str = "give another name="):
    """Hold `run_dir` (created if missing) for this process, a `FolderLock`; `RunLocked`, naming
    the folder, the holder's command and process id and what else to do (`elsewhere`), if another
    process holds it; `WriteError` naming the lock file when the folder or the file cannot be made."""
    run_dir = Path(run_dir)
    path = run_dir / LOCK
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        new = not path.exists()
        descriptor = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    except OSError as error:
        raise WriteError(f"could not write {path}: {error.strerror or error}") from None
    try:
        try:
            fcntl.flock(descriptor, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = holder_of(os.pread(descriptor, 256, 0).decode(errors="replace"))
            raise RunLocked(f"{run_dir} is in use by another {holder}; wait for it to end, or {elsewhere}") from None
        try:
            os.ftruncate(descriptor, 0)
            os.pwrite(descriptor, f"{os.getpid()} {command}\n".encode(), 0)
        except OSError as error:
            raise WriteError(f"could not write {path}: {error.strerror or error}") from None
        yield FolderLock(run_dir, new)
    finally:
        os.close(descriptor)  # releases the lock


# The run folders `LockOnRunStart` locked, by resolved path, until the command's `main` takes them.
HELD: dict[Path, tuple[contextlib.ExitStack, FolderLock]] = {}


class LockOnRunStart(Callback):
    """Hydra's `on_run_start` (configured under `hydra.callbacks`): the run folder's `run_lock` for
    the command `hydra.job.name`, taken before Hydra writes `.hydra/` or the log there, so a
    refused second command (one line, exit status 1) leaves the holder's files as they were."""

    def __init__(self, elsewhere: str = "give another hydra.run.dir="):
        self.elsewhere = elsewhere

    def on_run_start(self, config, **kwargs) -> None:
        run_dir, command = Path(config.hydra.run.dir).resolve(), config.hydra.job.name
        stack = contextlib.ExitStack()
        try:
            lock = stack.enter_context(run_lock(run_dir, command, self.elsewhere))
        except (RunLocked, WriteError) as err:
            raise SystemExit(f"{command}: error: {err}") from None
        HELD[run_dir] = (stack, lock)


@contextlib.contextmanager
def held(run_dir, command: str, elsewhere: str):
    """The `FolderLock` `LockOnRunStart` took on `run_dir`, else `run_lock(run_dir, command,
    elsewhere)` (a multirun's job folder); released at the end."""
    stack, lock = HELD.pop(Path(run_dir).resolve(), (None, None))
    if stack is None:
        with run_lock(run_dir, command, elsewhere) as lock:
            yield lock
    else:
        with stack:
            yield lock
