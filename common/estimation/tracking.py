"""Tracking the robot over epochs: its odometry fused with the UWB fixes (a Kalman filter).

The state is the robot's floor position ``(x, y)`` (its antenna height is
known).  Each epoch the odometry's displacement moves it, and the covariance
grows with the distance driven (wheel odometry drifts by a fraction of it:
scale error and heading drift) plus a little per step; then a UWB fix, if the
epoch has one, corrects it, unless it fails the gate: its innovation's
Mahalanobis distance over the fix's covariance (floored by the multipath the
fix cannot see, :attr:`TrackParams.fix_floor_m`) plus the prediction's must be
within the chi-square bound of two degrees of freedom.  A wild fix is thus
rejected by the motion, and an epoch without a fix is bridged by it.

The filter starts from a trusted fix (one the receiver could check: a link to
spare, or links that agreed).  A robot whose links are blocked where it starts
may have only fixes of exactly the links a fix needs, which fit any ranges, right
or wrong; such fixes start it too once ``init_consistent`` of them in a row agree,
moved by the odometry between them, within ``init_agree_m`` (wrong ones of that
kind jump by metres from epoch to epoch; right ones move as the wheels say).

The filter can be the one that is wrong (it followed a run of fixes that were
all off, or it started from one): after ``reinit_after`` checked fixes in a row
that it rejected, it starts again from the latest.  Checked: the receiver could
test the fix against its links (a link to spare, or links that agreed).  A fix
that is only plausible (it lies inside the receiver's prior) may start the filter
but does not restart it: among bodies that block two links at once, fixes of the
three left fit any ranges, and a run of eight of them metres off would otherwise
take the filter with them.

Pure: numpy in, numpy out.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["TrackParams", "Track", "clock_line"]


def clock_line(history, t_s: float) -> float:
    """The receiver clock's bias (s) at ``t_s`` from its tracked history ``[(t, bias), ...]``
    (oldest first): the last value with one point; with more, the robust line through them
    (Theil-Sen: the median of the pairwise slopes, and the median of the points moved along
    it to the latest time), extrapolated.  One wrong bias among them (a fix that left out the
    wrong link) moves neither, where the line through the last two points takes its rate
    from it and the window drifts off the pulses by that error every epoch."""
    if not history:
        raise ValueError("clock_line needs at least one (t, bias) point")
    ts = np.array([h[0] for h in history], float)
    bs = np.array([h[1] for h in history], float)
    if ts.size == 1:
        return float(bs[0])
    i, j = np.triu_indices(ts.size, 1)
    dt = ts[j] - ts[i]
    ok = dt > 0
    if not ok.any():
        return float(np.median(bs))
    slope = float(np.median((bs[j] - bs[i])[ok] / dt[ok]))
    at_last = float(np.median(bs + slope * (ts[-1] - ts)))
    return at_last + slope * (t_s - ts[-1])


@dataclass(frozen=True)
class TrackParams:
    """The filter's model of the odometry and of the fixes."""

    #: odometry error, 1 sigma, as a fraction of the distance driven (scale and heading)
    odo_fraction: float = 0.03
    #: odometry noise per epoch (m)
    odo_step_m: float = 0.002
    #: standard deviation floor of a UWB fix (m): the multipath its own covariance omits
    fix_floor_m: float = 0.005
    #: gate on the innovation's squared Mahalanobis distance (chi-square, 2 dof, p = 0.999)
    gate_chi2: float = 13.8
    #: trusted fixes rejected in a row before the filter restarts from the latest
    reinit_after: int = 8
    #: untrusted fixes in a row that must agree with the odometry to start the filter
    #: (0: only a trusted fix starts it)
    init_consistent: int = 5
    #: how far they may disagree (m), plus the odometry's own error over the run
    init_agree_m: float = 0.05


class Track:
    """A Kalman filter of the robot's floor position (see the module's text)."""

    def __init__(self, params: TrackParams = TrackParams()):
        self.params = params
        self.x: np.ndarray | None = None
        self.P = np.eye(2)
        self.rejected_run = 0
        self.counts = {"init": 0, "init_moving": 0, "accepted": 0, "rejected": 0, "reinit": 0, "bridged": 0}
        #: before the start: recent untrusted fixes, each moved along by the odometry since
        #: (position, covariance, distance driven since)
        self._pending: list[tuple[np.ndarray, np.ndarray, float]] = []

    @property
    def ready(self) -> bool:
        return self.x is not None

    def predict(self, displacement_m: np.ndarray) -> None:
        """Move by the odometry's displacement (m, floor) and grow the covariance."""
        d = np.asarray(displacement_m, float)[:2]
        p = self.params
        if self.x is None:
            step = float(np.hypot(*d))
            self._pending = [(z + d, R, driven + step) for z, R, driven in self._pending]
            return
        q = (p.odo_fraction * float(np.hypot(*d))) ** 2 + p.odo_step_m ** 2
        self.x = self.x + d
        self.P = self.P + q * np.eye(2)

    def update(self, z_m: np.ndarray | None, cov_m2: np.ndarray | None, trusted: bool,
               checked: bool | None = None) -> str:
        """Correct with a fix ``z`` (floor position, its 2x2 or 3x3 covariance), or bridge an
        epoch without one (``z`` None).  ``trusted``: the receiver would track with this fix;
        ``checked`` (default: ``trusted``): it could test it against its links, so that it may
        restart a filter that rejects it.  Returns what happened: init, accepted, rejected,
        reinit or bridged."""
        checked = trusted if checked is None else checked
        p = self.params
        if z_m is None:
            self.counts["bridged"] += int(self.x is not None)
            return "bridged"
        z = np.asarray(z_m, float)[:2]
        R = np.asarray(cov_m2, float)[:2, :2] + p.fix_floor_m ** 2 * np.eye(2)
        if self.x is None:
            if trusted:
                self.x, self.P, self._pending = z.copy(), R.copy(), []
                self.counts["init"] += 1
                return "init"
            return self._start_moving(z, R)
        S = self.P + R
        nu = z - self.x
        d2 = float(nu @ np.linalg.solve(S, nu))
        if d2 > p.gate_chi2:
            self.rejected_run += int(checked)
            if self.rejected_run >= p.reinit_after:
                self.x, self.P, self.rejected_run = z.copy(), R.copy(), 0
                self.counts["reinit"] += 1
                return "reinit"
            self.counts["rejected"] += 1
            return "rejected"
        K = self.P @ np.linalg.inv(S)
        self.x = self.x + K @ nu
        self.P = (np.eye(2) - K) @ self.P
        self.P = 0.5 * (self.P + self.P.T)
        self.rejected_run = 0
        self.counts["accepted"] += 1
        return "accepted"

    def _start_moving(self, z: np.ndarray, R: np.ndarray) -> str:
        """An untrusted fix before the start: the filter starts when the last
        ``init_consistent`` of them agree along the odometry (see the module's text)."""
        p = self.params
        if p.init_consistent <= 0:
            return "rejected"
        # the run so far, kept only while every member agrees with the newest fix
        tol = [p.init_agree_m + p.odo_fraction * driven for _, _, driven in self._pending]
        if any(float(np.hypot(*(q - z))) > t for (q, _, _), t in zip(self._pending, tol)):
            self._pending = []
        self._pending = (self._pending + [(z, R, 0.0)])[-p.init_consistent:]
        if len(self._pending) < p.init_consistent:
            return "rejected"
        pts = np.array([q for q, _, _ in self._pending])
        spread = float(np.max(np.hypot(*(pts - z).T)))
        self.x, self.P, self._pending = z.copy(), R + spread ** 2 * np.eye(2), []
        self.counts["init_moving"] += 1
        return "init"
