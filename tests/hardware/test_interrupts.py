"""Ctrl-C held back for a bounded time: a real SIGINT to this process, inside and past the deferral."""

from __future__ import annotations

import os
import signal
import threading

import pytest

from hardware.interrupts import deferred_interrupts


def _ctrl_c() -> None:
    # CPython runs the handler of a signal a process sends itself before os.kill returns: nothing to wait for.
    os.kill(os.getpid(), signal.SIGINT)


def test_a_ctrl_c_inside_is_deferred_and_reported_and_the_block_runs_to_its_end():
    handler = signal.getsignal(signal.SIGINT)
    told, ran = [], []
    with deferred_interrupts(3600.0, lambda: told.append("deferred")):
        _ctrl_c()
        _ctrl_c()
        ran.append("the rest of the block")
    assert told == ["deferred", "deferred"] and ran == ["the rest of the block"]
    assert signal.getsignal(signal.SIGINT) is handler


def test_past_the_timeout_a_ctrl_c_is_honoured_and_the_handler_restored():
    handler = signal.getsignal(signal.SIGINT)
    told = []
    with pytest.raises(KeyboardInterrupt), deferred_interrupts(0.0, lambda: told.append("deferred")):
        _ctrl_c()
    assert told == []
    assert signal.getsignal(signal.SIGINT) is handler


def test_outside_the_main_thread_it_installs_nothing():
    handler = signal.getsignal(signal.SIGINT)
    inside = []

    def block():
        with deferred_interrupts(3600.0, lambda: None):
            inside.append(signal.getsignal(signal.SIGINT))

    thread = threading.Thread(target=block)
    thread.start()
    thread.join()
    assert inside == [handler]
