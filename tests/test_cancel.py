"""ibrush.core.cancel (issue 27): a deadline stops the work of its own thread only, at a checkpoint;
the process's shutdown stops every thread's."""
from __future__ import annotations

import threading
import time

import pytest

from ibrush.core import cancel
from ibrush.core.cancel import Cancelled, checkpoint, deadline


def test_a_deadline_stops_its_own_work_at_a_checkpoint_and_no_other_threads():
    other = []

    def elsewhere():
        time.sleep(0.05)
        try:
            checkpoint()
            other.append("ran")
        except Cancelled:
            other.append("stopped")

    with deadline(0.5, "painting a stroke"):
        checkpoint()  # in time
        t = threading.Thread(target=elsewhere)
        t.start()
        time.sleep(0.6)
        with pytest.raises(Cancelled, match="painting a stroke took longer than the 0.5 s") as e:
            checkpoint()
        assert e.value.seconds == 0.5
        t.join()
    assert other == ["ran"]
    checkpoint()  # out of the block: no deadline


def test_an_inner_deadline_never_extends_the_outer_one():
    with deadline(0.01):
        with deadline(100):
            assert cancel.remaining() < 0.02
    assert cancel.remaining() is None


def test_shutdown_stops_every_thread():
    seen = []

    def worker():
        try:
            for _ in range(1000):
                checkpoint()
                time.sleep(0.005)
            seen.append("finished")
        except Cancelled as exc:
            seen.append(str(exc))

    t = threading.Thread(target=worker)
    t.start()
    time.sleep(0.02)
    try:
        cancel.shutdown()
        t.join(2)
        assert not t.is_alive() and "shutting down" in seen[0]
    finally:
        cancel.reset_shutdown()
    checkpoint()
