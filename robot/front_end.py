"""The robot's emulated radio front end in a process of its own.

A real receiver's front end (antenna, mixer, ADC) records the samples in hardware
while the processor estimates the last epoch; in the emulator the recording is the
synthesis of the received frames (the channel, the noise), which costs more CPU
than the estimation.  Run in the robot's process it competes with the receiver for
one core; here it runs beside it, as the hardware would: the robot asks for a
capture (epoch time, anchors, capture window) and gets the frames back through
shared memory, the next epoch's capture synthesized while the receiver works.

The worker is a fork of the robot's emulator, made before any network session is
opened, so it holds the same scene, clock and random streams; only it draws the
captures from then on.  It exits when the robot closes it or goes away (its pipe
closes).  Any error in a capture comes back to the robot as that error; if the worker
dies, the robot logs it and makes its captures itself from then on.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
from multiprocessing import resource_tracker, shared_memory

import numpy as np

__all__ = ["FrontEndProcess"]

_SLOTS = 2          # a capture handed to the robot stays valid while the next one is made


def _serve(emu, conn) -> None:
    """The worker: capture requests in, frames out through ``_SLOTS`` shared blocks."""
    # the robot stops it (or its pipe closing does), not the terminal nor a signal to the group
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    blocks: list[shared_memory.SharedMemory | None] = [None] * _SLOTS
    slot = 0
    try:
        while True:
            try:
                msg = conn.recv()
            except (EOFError, OSError):
                return
            if msg is None:
                return
            key, args = msg
            try:
                frames = emu._capture(*args)
                dt, sizes = np.result_type(*frames), [f.size for f in frames]
                need = max(int(sum(sizes)) * dt.itemsize, 1)
                blk = blocks[slot]
                if blk is None or blk.size < need:
                    if blk is not None:
                        blk.close()
                        blk.unlink()
                    blk = blocks[slot] = shared_memory.SharedMemory(create=True, size=max(need + need // 2, 1 << 20))
                out = np.ndarray(int(sum(sizes)), dt, buffer=blk.buf)
                np.concatenate([np.asarray(f, dt).ravel() for f in frames], out=out)
                del out
                conn.send(("ok", key, blk.name, dt.str, sizes))
                slot = (slot + 1) % _SLOTS
            except Exception as exc:                    # noqa: BLE001 - handed to the robot as is
                conn.send(("error", key, exc))
    finally:
        for blk in blocks:
            if blk is not None:
                blk.close()
                blk.unlink()


class FrontEndProcess:
    """The emulator's captures made in a forked worker (:mod:`robot.front_end`).

    ``submit(key, args)`` asks for ``emu._capture(*args)`` without waiting; ``result(key)``
    waits for it (None if the last request was another capture: its frames are thrown
    away); ``capture(key, args)`` does both.  The frames returned are read-only views of
    shared memory, valid until the request after next.  If the worker dies, the error is
    logged once and the captures are made in this process from then on."""

    def __init__(self, emu, log=None):
        ctx = mp.get_context("fork")
        self._emu, self._log = emu, log
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(target=_serve, args=(emu, child), daemon=True, name="front-end")
        self._proc.start()
        child.close()
        self._pending = None            # (key, args) asked of the worker and not yet taken
        self.dead: str | None = None    # why the worker is gone (captures then made here)
        self._attached: dict[str, shared_memory.SharedMemory] = {}

    @property
    def pid(self) -> int:
        return self._proc.pid

    def submit(self, key, args) -> None:
        if self._pending is not None and self.dead is None:
            self._take()
        self._pending = (key, args)
        if self.dead is None:
            try:
                self._conn.send((key, args))
            except (OSError, ValueError) as exc:
                self._died(f"its pipe failed ({exc})")

    def result(self, key):
        if self._pending is None:
            return None
        if self.dead is not None:
            k, args = self._pending
            self._pending = None
            return self._emu._capture(*args) if k == key else None
        got_key, frames = self._take()
        return frames if got_key == key else None

    def capture(self, key, args) -> list[np.ndarray]:
        self.submit(key, args)
        return self.result(key)

    def _died(self, why: str) -> None:
        self._proc.join(1.0)
        self.dead = f"{why}; exit code {self._proc.exitcode}"
        if self._log is not None:
            self._log.error("the front-end process is gone (%s): captures made in the robot's process "
                            "from now on", self.dead)

    def _take(self):
        key, args = self._pending
        try:
            msg = self._conn.recv()
        except (EOFError, OSError):
            self._died("its pipe closed")
            self._pending = None
            return key, self._emu._capture(*args)
        self._pending = None
        if msg[0] == "error":
            raise msg[2]
        _, key, name, dt, sizes = msg
        blk = self._attached.get(name)
        if blk is None:
            # the worker owns the block (it unlinks it); only map it here, untracked
            blk = self._attached[name] = shared_memory.SharedMemory(name=name)
            resource_tracker.unregister(blk._name, "shared_memory")
        flat = np.ndarray(int(sum(sizes)), np.dtype(dt), buffer=blk.buf)
        flat.flags.writeable = False
        ends = np.cumsum(sizes)
        return key, [flat[e - n:e] for n, e in zip(sizes, ends)]

    def close(self) -> None:
        if self.dead is None:
            try:
                if self._pending is not None:
                    self._take()
                self._conn.send(None)
            except (OSError, ValueError, RuntimeError):
                pass
        self._proc.join(5.0)
        if self._proc.is_alive():
            os.kill(self._proc.pid, signal.SIGKILL)
            self._proc.join(1.0)
        self._conn.close()
        for blk in self._attached.values():
            try:
                blk.close()
            except BufferError:
                pass            # a frame view still alive: the mapping goes with the process
        self._attached.clear()
