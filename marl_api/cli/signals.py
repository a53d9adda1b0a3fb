"""Ctrl-C (SIGINT) and SIGTERM end a command at once with one line, never a traceback.

Within `with stop_on_signals():` both raise `Stopped` in the main thread, so that every `finally`
of the command runs (locks released, temporary files and folders removed); `stopped(command)`
turns it into the line `<command>: stopped by <signal>...` and the exit status 128 + the
signal's number. On leaving the block the previous handlers are back.

An exception raised by a signal handler lands at whatever instruction the main thread is at. In
this project's code, or a user's (a problem's simulator), every instruction may be interrupted:
their cleanups are `finally` blocks. Inside a library (the standard library, an installed
package) it may land between a lock's acquire and the block that releases it (a queue's, the
logging module's, TensorBoard's writer: its `close` in a `finally` then waits forever), or in a
module's initialisation (an import that then fails as an `ImportError` with a traceback). So while
the innermost frame is a library's, the stop waits for the library to return to the caller's code,
looking again every `RETRY` seconds (by `SIGALRM`); after `NOTICE` seconds it says so on stderr,
and after `DEADLINE` seconds (a library call that does not return: a supervisor's SIGKILL follows
its SIGTERM within about 30 s) it stops where the thread is, as does a second SIGINT or SIGTERM.
"""

from __future__ import annotations

import contextlib
import os
import signal
import site
import sys
import sysconfig
import time
from pathlib import Path

RETRY, NOTICE, DEADLINE = 0.02, 1.0, 10.0  # seconds
STOPS = (signal.SIGINT, signal.SIGTERM)

OWN = os.path.realpath(Path(__file__).parents[1]) + os.sep  # marl_api, wherever it is installed


def library_folders() -> tuple[str, ...]:
    """The folders that hold libraries: the standard library's, the environment's, the system's
    and the user's site-packages, and any such folder on `sys.path` (`--system-site-packages`,
    Debian's dist-packages, `PYTHONPATH`)."""
    folders = [sysconfig.get_paths()[key] for key in ("stdlib", "platstdlib", "purelib", "platlib")]
    folders += [*site.getsitepackages(), site.getusersitepackages()]
    folders += [p for p in sys.path if Path(p).name in ("site-packages", "dist-packages")]
    return tuple(sorted({os.path.realpath(folder) + os.sep for folder in folders}))


LIBRARIES = library_folders()


class Stopped(BaseException):
    """SIGINT or SIGTERM reached the command; its text is the signal's name. A `BaseException`, like
    `KeyboardInterrupt`, so that no `except Exception` on the way takes it for a fault (an unreadable
    checkpoint) and goes on."""

    def exit_status(self) -> int:
        return 128 + signal.Signals[str(self)].value


def interruptible(frame) -> bool:
    """Whether an exception may be raised at `frame`'s current instruction: the frame is this
    project's code or a user's, not a library's (`LIBRARIES`, frozen modules, generated code)."""
    if frame is None:  # no Python frame runs: the interpreter is between them
        return True
    file = frame.f_code.co_filename
    if file.startswith("<"):  # <frozen importlib._bootstrap>, <string>
        return False
    file = os.path.realpath(file)
    return file.startswith(OWN) or not file.startswith(LIBRARIES)


class _Waiting:
    """The stop that waits for the main thread to leave a library: its signal, since when, and
    whether stderr was told."""

    signum: int | None = None
    since: float = 0.0
    told: bool = False


_waiting = _Waiting()


def _stop_now(signum: int) -> None:
    signal.setitimer(signal.ITIMER_REAL, 0)
    _waiting.signum = None
    raise Stopped(signal.Signals(signum).name)


def _stop(signum, frame) -> None:
    if signum == signal.SIGALRM:  # the next look, while a stop waits
        if _waiting.signum is None:
            return
        signum, waited = _waiting.signum, time.monotonic() - _waiting.since
        if interruptible(frame) or waited >= DEADLINE:
            _stop_now(signum)
        if waited >= NOTICE and not _waiting.told:
            _waiting.told = True  # os.write: print could meet the lock of the stderr it interrupted
            name = signal.Signals(signum).name
            os.write(
                2, f"{name}: stopping once the library call running now returns ({name} again: at once)\n".encode()
            )
    elif _waiting.signum is not None or interruptible(frame):  # a second stop signal, or a safe place
        _stop_now(signum)
    else:
        _waiting.signum, _waiting.since, _waiting.told = signum, time.monotonic(), False
    signal.setitimer(signal.ITIMER_REAL, RETRY)


@contextlib.contextmanager
def stop_on_signals():
    """Within the block, SIGINT and SIGTERM raise `Stopped` in the main thread (module docstring);
    the previous handlers are back after it, and a stop still waiting then is dropped (the block's
    work is done)."""
    previous = {signum: signal.getsignal(signum) for signum in (*STOPS, signal.SIGALRM)}
    _waiting.signum = None
    for signum in previous:
        signal.signal(signum, _stop)
    signal.siginterrupt(signal.SIGALRM, False)  # the looks restart a blocking call, not break it
    try:
        yield
    finally:
        signal.setitimer(signal.ITIMER_REAL, 0)
        _waiting.signum = None
        for signum, handler in previous.items():
            signal.signal(signum, handler)


@contextlib.contextmanager
def stopped(command: str, outcome: str = "nothing was written"):
    """Run the block within `stop_on_signals`; a `Stopped` ends the process with one line on stderr
    naming the signal and `outcome`."""
    try:
        with stop_on_signals():
            yield
    except Stopped as err:
        print(f"{command}: stopped by {err}; {outcome}", file=sys.stderr, flush=True)
        raise SystemExit(err.exit_status()) from None
