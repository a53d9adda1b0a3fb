"""Ctrl-C (SIGINT) and SIGTERM end a command at once with one line, never a traceback.

`stop_on_signals()` makes both raise `Stopped` in the main thread, so that every `finally` of the
command runs (locks released, temporary files and folders removed); `stopped(command)` turns it
into the line `<command>: stopped by <signal>...` and the exit status 128 + the signal's number.

An exception raised by a signal handler lands at whatever instruction the main thread is at. In
this project's code, or a user's (a problem's simulator), every instruction may be interrupted:
their cleanups are `finally` blocks. Inside a library (the standard library, an installed
package) it may land between a lock's acquire and the block that releases it (a queue's, the
logging module's, TensorBoard's writer: its `close` in a `finally` then waits forever), or in a
module's initialisation (an import that then fails as an `ImportError` with a traceback). So while
the innermost frame is a library's, the stop waits for the library to return to the caller's code
(`RETRY` seconds apart, by `SIGALRM`); a second SIGINT or SIGTERM stops at once.
"""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import sysconfig
from pathlib import Path

RETRY = 0.005  # seconds between the looks at where the main thread is, while a stop waits

OWN = os.path.realpath(Path(__file__).parents[1]) + os.sep  # marl_api, wherever it is installed
LIBRARIES = tuple(
    os.path.realpath(sysconfig.get_paths()[key]) + os.sep for key in ("stdlib", "platstdlib", "purelib", "platlib")
)
_waiting: list[int] = []  # the signal whose stop waits for the main thread to leave a library


class Stopped(BaseException):
    """SIGINT or SIGTERM reached the command; its text is the signal's name. A `BaseException`, like
    `KeyboardInterrupt`, so that no `except Exception` on the way takes it for a fault (an unreadable
    checkpoint) and goes on."""

    def exit_status(self) -> int:
        return 128 + signal.Signals[str(self)].value


def interruptible(frame) -> bool:
    """Whether an exception may be raised at `frame`'s current instruction: the frame is this
    project's code or a user's, not a library's (the standard library, frozen modules, an installed
    package other than this one)."""
    if frame is None:
        return True
    file = frame.f_code.co_filename
    if file.startswith("<"):  # <frozen importlib._bootstrap>, <string>
        return False
    file = os.path.realpath(file)
    return file.startswith(OWN) or not file.startswith(LIBRARIES)


def _stop(signum, frame) -> None:
    if signum == signal.SIGALRM:  # the next look, while a stop waits
        if not _waiting:
            return
        signum = _waiting[0]
    elif _waiting:  # a second stop signal: at once
        _waiting.clear()
        raise Stopped(signal.Signals(signum).name)
    if interruptible(frame):
        _waiting.clear()
        signal.setitimer(signal.ITIMER_REAL, 0)
        raise Stopped(signal.Signals(signum).name)
    _waiting[:] = [signum]
    signal.setitimer(signal.ITIMER_REAL, RETRY)


def stop_on_signals() -> None:
    """From now on SIGINT and SIGTERM raise `Stopped` in the main thread, at once in this project's
    code or a user's, once the main thread is back from a library call there (a second signal: at
    once)."""
    _waiting.clear()
    for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGALRM):
        signal.signal(signum, _stop)


@contextlib.contextmanager
def stopped(command: str, outcome: str = "nothing was written"):
    """Run the block with `stop_on_signals`; a `Stopped` ends the process with one line on stderr
    naming the signal and `outcome`."""
    stop_on_signals()
    try:
        yield
    except Stopped as err:
        print(f"{command}: stopped by {err}; {outcome}", file=sys.stderr, flush=True)
        raise SystemExit(err.exit_status()) from None
