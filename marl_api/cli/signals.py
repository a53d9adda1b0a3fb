"""Ctrl-C (SIGINT) and SIGTERM end a command at once with one line, never a traceback.

`stop_on_signals()` makes both raise `Stopped` in the main thread, so that every `finally` of the
command runs (locks released, temporary files and folders removed); `stopped(command)` turns it
into the line `<command>: stopped by <signal>...` and the exit status 128 + the signal's number.
"""

from __future__ import annotations

import contextlib
import signal
import sys


class Stopped(BaseException):
    """SIGINT or SIGTERM reached the command; its text is the signal's name. A `BaseException`, like
    `KeyboardInterrupt`, so that no `except Exception` on the way takes it for a fault (an unreadable
    checkpoint) and goes on."""

    def exit_status(self) -> int:
        return 128 + signal.Signals[str(self)].value


def _raise_stopped(signum, frame) -> None:
    raise Stopped(signal.Signals(signum).name)


def stop_on_signals() -> None:
    """From now on SIGINT and SIGTERM raise `Stopped` in the main thread."""
    signal.signal(signal.SIGINT, _raise_stopped)
    signal.signal(signal.SIGTERM, _raise_stopped)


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
