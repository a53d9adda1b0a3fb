"""One process a run folder: `with run_lock(run_dir):` around everything that writes a run.

The lock is an exclusive `flock` on `<run>/.lock`, which the operating system releases when the
process ends in any way (SIGKILL included), so a killed run never leaves a stale lock; the file
names the holder's process id for the refusal of a second process.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
from pathlib import Path

LOCK = ".lock"


class RunLocked(RuntimeError):
    """Another live process holds the run folder."""


@contextlib.contextmanager
def run_lock(run_dir):
    """Hold `run_dir` (created if missing) for this process; `RunLocked`, naming the folder and
    the holder's process id, if another process holds it."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    descriptor = os.open(run_dir / LOCK, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(descriptor, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(descriptor, 64, 0).decode(errors="replace").strip() or "unknown"
            raise RunLocked(
                f"{run_dir} is in use by another marl-train (process {holder}); wait for it to end, "
                f"or give another name="
            ) from None
        os.ftruncate(descriptor, 0)
        os.pwrite(descriptor, f"{os.getpid()}\n".encode(), 0)
        yield run_dir
    finally:
        os.close(descriptor)  # releases the lock
