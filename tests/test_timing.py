"""drives.timing: the loop thread's real-time scheduling, where the OS permits it."""

from __future__ import annotations

import os
import threading

import pytest

from drives.timing import realtime

linux = pytest.mark.skipif(not hasattr(os, "sched_setscheduler"), reason="no SCHED_FIFO here")


def _fifo_permitted() -> bool:
    try:
        before = os.sched_getscheduler(0), os.sched_getparam(0)
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
    except OSError:
        return False
    os.sched_setscheduler(0, *before)
    return True


@linux
def test_the_block_runs_under_fifo_and_the_thread_gets_its_scheduling_back() -> None:
    if not _fifo_permitted():
        pytest.skip("SCHED_FIFO not permitted for this user")
    before = os.sched_getscheduler(0), os.sched_getparam(0).sched_priority
    with realtime(50) as scheduling:
        assert scheduling == "SCHED_FIFO 50"
        assert os.sched_getscheduler(0) == os.SCHED_FIFO
        assert os.sched_getparam(0).sched_priority == 50
        seen: list[int] = []
        other = threading.Thread(target=lambda: seen.append(os.sched_getscheduler(0)))
        other.start()
        other.join()
        assert seen == [os.SCHED_FIFO]  # threads started inside inherit it (documented)
    assert (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority) == before


def test_priority_zero_leaves_the_thread_alone() -> None:
    before = os.sched_getscheduler(0) if hasattr(os, "sched_getscheduler") else None
    with realtime(0) as scheduling:
        assert scheduling.startswith("normal")
        if before is not None:
            assert os.sched_getscheduler(0) == before


@linux
def test_a_refusal_is_reported_not_raised(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(*_: object) -> None:
        raise PermissionError(1, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    with realtime(50) as scheduling:
        assert scheduling == "normal (SCHED_FIFO 50 not permitted: Operation not permitted)"
