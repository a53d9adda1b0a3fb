"""SIGINT and SIGTERM raise `Stopped` at once in the project's or a user's code, and only once the
main thread is back from a library call (where an exception could leave a lock held); a second
signal stops at once (marl_api.cli.signals)."""

from __future__ import annotations

import os
import signal
import threading
import time
from types import SimpleNamespace

import pytest

from marl_api.cli import signals
from marl_api.cli.signals import Stopped


@pytest.fixture(autouse=True)
def handlers():
    kept = {signum: signal.getsignal(signum) for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGALRM)}
    signals.stop_on_signals()
    yield
    signal.setitimer(signal.ITIMER_REAL, 0)
    for signum, handler in kept.items():
        signal.signal(signum, handler)


def send(*delays: float, signum=signal.SIGINT) -> None:
    for delay in delays:
        threading.Timer(delay, os.kill, (os.getpid(), signum)).start()


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_stop_in_the_callers_code_is_at_once(signum):
    send(0.05, signum=signum)
    start = time.monotonic()
    with pytest.raises(Stopped, match=signum.name):
        while time.monotonic() < start + 5:
            pass
    assert time.monotonic() - start < 1


def test_a_stop_inside_a_library_call_waits_for_it_to_return():
    send(0.05)
    returned, start = [], time.monotonic()
    with pytest.raises(Stopped, match="SIGINT"):
        returned.append(threading.Event().wait(0.5))  # threading.py: a library's frame, waiting
        time.sleep(5)  # this file's code: the stop lands here
    assert returned == [False]
    assert time.monotonic() - start < 1.5


def test_a_second_signal_stops_inside_a_library_call_at_once():
    send(0.05, 0.1)
    returned, start = [], time.monotonic()
    with pytest.raises(Stopped, match="SIGINT"):
        returned.append(threading.Event().wait(3))
    assert returned == [] and time.monotonic() - start < 2


def at(function) -> SimpleNamespace:
    """A frame executing `function` (all `interruptible` reads of it)."""
    return SimpleNamespace(f_code=function.__code__)


def test_where_a_stop_may_land():
    assert signals.interruptible(None)
    assert signals.interruptible(at(signals.interruptible))  # this project's code
    assert signals.interruptible(at(test_where_a_stop_may_land))  # a user's
    assert not signals.interruptible(at(threading.Event.wait))  # the standard library
    assert not signals.interruptible(at(pytest.raises))  # an installed package
