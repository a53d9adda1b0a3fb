"""SIGINT and SIGTERM raise `Stopped` at once in the project's or a user's code, and only once the
main thread is back from a library call (where an exception could leave a lock held); a second
signal, or the deadline, stops at once; the handlers before the block are back after it
(marl_api.cli.signals)."""

from __future__ import annotations

import os
import signal
import threading
import time
from types import SimpleNamespace

import pytest

from marl_api.cli import signals
from marl_api.cli.signals import Stopped


def send(signum=signal.SIGINT, after: float = 0.05, when=lambda: True) -> None:
    """`signum` to this process from another thread, `after` seconds once `when()` holds."""

    def later():
        while not when():
            time.sleep(0.005)
        time.sleep(after)
        os.kill(os.getpid(), signum)

    threading.Thread(target=later, daemon=True).start()


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_a_stop_in_the_callers_code_is_at_once(signum):
    start = time.monotonic()
    with pytest.raises(Stopped, match=signum.name), signals.stop_on_signals():
        send(signum)
        while time.monotonic() < start + 5:
            pass
    assert time.monotonic() - start < 2


def test_a_stop_inside_a_library_call_waits_for_it_to_return():
    returned, start = [], time.monotonic()
    with pytest.raises(Stopped, match="SIGINT"), signals.stop_on_signals():
        send()
        returned.append(threading.Event().wait(0.5))  # threading.py: a library's frame, waiting
        time.sleep(5)  # this file's code: the stop lands here
    assert returned == [False]
    assert time.monotonic() - start < 2.5


def test_a_second_signal_stops_inside_a_library_call_at_once():
    returned, start = [], time.monotonic()
    with pytest.raises(Stopped, match="SIGINT"), signals.stop_on_signals():
        send()
        send(after=0.0, when=lambda: signals._waiting.signum is not None)  # once the first one waits
        returned.append(threading.Event().wait(5))
    assert returned == [] and time.monotonic() - start < 4


def test_a_library_call_that_does_not_return_is_stopped_at_the_deadline(monkeypatch, capfd):
    monkeypatch.setattr(signals, "NOTICE", 0.1)
    monkeypatch.setattr(signals, "DEADLINE", 0.3)
    start = time.monotonic()
    with pytest.raises(Stopped, match="SIGTERM"), signals.stop_on_signals():
        send(signal.SIGTERM)
        threading.Event().wait(5)
    assert time.monotonic() - start < 4
    assert "SIGTERM: stopping once the library call running now returns" in capfd.readouterr().err


def test_the_handlers_before_the_block_are_back_after_it():
    before = {signum: signal.getsignal(signum) for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGALRM)}
    with signals.stop_on_signals():
        assert signal.getsignal(signal.SIGINT) is not before[signal.SIGINT]
    assert {signum: signal.getsignal(signum) for signum in before} == before
    assert signal.getitimer(signal.ITIMER_REAL) == (0.0, 0.0)


def at(function) -> SimpleNamespace:
    """A frame executing `function` (all `interruptible` reads of it)."""
    return SimpleNamespace(f_code=function.__code__)


def test_where_a_stop_may_land():
    assert signals.interruptible(None)
    assert signals.interruptible(at(signals.interruptible))  # this project's code
    assert signals.interruptible(at(test_where_a_stop_may_land))  # a user's
    assert not signals.interruptible(at(threading.Event.wait))  # the standard library
    assert not signals.interruptible(at(pytest.raises))  # an installed package
