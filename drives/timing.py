"""Timing help for the threads that keep a cycle: the loop and the simulated drives."""

from __future__ import annotations

import os
import sys
from collections.abc import Iterator
from contextlib import contextmanager


def tighten_timer_slack() -> None:
    """Ask Linux to wake this thread's timed waits on time: the default timer slack of
    50 us is added to every sleep and timed wait, which is most of a 1 kHz cycle's start
    jitter. Best effort; elsewhere nothing happens."""
    if not sys.platform.startswith("linux"):
        return
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(29, 1, 0, 0, 0)  # PR_SET_TIMERSLACK, 1 ns
    except (OSError, AttributeError):
        pass


@contextmanager
def realtime(priority: int) -> Iterator[str]:
    """Run the calling thread under ``SCHED_FIFO`` at ``priority`` (1-99) for the block,
    where the OS permits it (root, or an ``rtprio`` limit): a woken real-time thread runs at
    once instead of waiting for the time slice of whatever else is busy on its core, which
    is most of a loaded machine's late cycles. Its previous scheduling is restored after.

    Yields how the thread is scheduled, for the run's summary: ``"SCHED_FIFO 50"``, or
    ``"normal"`` with the reason. ``priority`` 0 leaves the thread as it is. Threads the
    block starts inherit the policy, so start helpers before it.
    """
    if priority <= 0:
        yield "normal (stream.realtime_priority is 0)"
        return
    if not hasattr(os, "sched_setscheduler"):
        yield "normal (no SCHED_FIFO on this OS)"
        return
    policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except OSError as exc:
        yield f"normal (SCHED_FIFO {priority} not permitted: {exc.strerror})"
        return
    try:
        yield f"SCHED_FIFO {priority}"
    finally:
        os.sched_setscheduler(0, policy, param)
