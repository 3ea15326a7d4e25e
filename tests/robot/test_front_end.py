"""The emulated front end in a process of its own (robot/front_end.py): a real forked
worker, real shared memory."""

import logging
import os
import signal

import numpy as np

from robot.front_end import FrontEndProcess
from tests.common.test_receiver import DETECTOR, _views


def _emulator(seed: int):
    from common.edge.scenario import default_scenario
    sc = default_scenario()
    return sc.emulator(sc.robots[0], np.random.default_rng(seed), DETECTOR), _views(sc)


def _run(emu, views, epochs, prepare: bool, first: int = 0):
    outs = []
    for k in range(first, first + epochs):
        if prepare:
            emu.prepare(k / 10, views, False)
        outs.append(emu.epoch(k / 10, views, False).result)
    return outs


def test_captures_made_in_the_front_end_process_are_the_ones_made_inline():
    inline, views = _emulator(4)
    remote, _ = _emulator(4)
    front = FrontEndProcess(remote)
    remote.front_end = front
    try:
        assert front.pid != os.getpid()
        # acquisition first (captures asked one by one), then tracking with the next epoch's
        # capture asked ahead; the worker draws the same random streams in the same order
        a = _run(inline, views, 3, False) + _run(inline, views, 3, True, 3)
        b = _run(remote, views, 3, False) + _run(remote, views, 3, True, 3)
        for ra, rb in zip(a, b):
            assert np.array_equal(ra.toa_s, rb.toa_s)
            assert np.array_equal(ra.fix.position_m, rb.fix.position_m)
        # a capture asked ahead for other anchors is thrown away, the epoch asks for its own
        remote.prepare(0.6, views[:3], False)
        out = remote.epoch(0.6, views, False).result
        assert out.toa_s.size == 4 and out.fix is not None
        frames = front.capture(("k",), (0.7, views, False, 0.0))
        assert len(frames) == 4 and not frames[0].flags.writeable
    finally:
        front.close()
    assert not front._proc.is_alive()


def test_a_front_end_process_that_dies_leaves_the_robot_fixing(caplog):
    emu, views = _emulator(5)
    front = FrontEndProcess(emu, logging.getLogger("test-front-end"))
    emu.front_end = front
    try:
        _run(emu, views, 3, True)
        emu.prepare(0.3, views, False)          # asked of the worker, then the worker is killed
        os.kill(front.pid, signal.SIGKILL)
        front._proc.join(5)
        with caplog.at_level(logging.ERROR, "test-front-end"):
            outs = _run(emu, views, 4, True, 3)
        assert front.dead is not None and "exit code -9" in front.dead
        assert any("front-end process is gone" in r.getMessage() for r in caplog.records)
        assert all(r.fix is not None for r in outs)
    finally:
        front.close()
