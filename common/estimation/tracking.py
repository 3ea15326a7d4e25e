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

The filter can be the one that is wrong (it followed a run of fixes that were
all off, or it started from one): after ``reinit_after`` trusted fixes in a row
that it rejected, it starts again from the latest.

Pure: numpy in, numpy out.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["TrackParams", "Track"]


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


class Track:
    """A Kalman filter of the robot's floor position (see the module's text)."""

    def __init__(self, params: TrackParams = TrackParams()):
        self.params = params
        self.x: np.ndarray | None = None
        self.P = np.eye(2)
        self.rejected_run = 0
        self.counts = {"init": 0, "accepted": 0, "rejected": 0, "reinit": 0, "bridged": 0}

    @property
    def ready(self) -> bool:
        return self.x is not None

    def predict(self, displacement_m: np.ndarray) -> None:
        """Move by the odometry's displacement (m, floor) and grow the covariance."""
        if self.x is None:
            return
        d = np.asarray(displacement_m, float)[:2]
        p = self.params
        q = (p.odo_fraction * float(np.hypot(*d))) ** 2 + p.odo_step_m ** 2
        self.x = self.x + d
        self.P = self.P + q * np.eye(2)

    def update(self, z_m: np.ndarray | None, cov_m2: np.ndarray | None, trusted: bool) -> str:
        """Correct with a fix ``z`` (floor position, its 2x2 or 3x3 covariance), or bridge an
        epoch without one (``z`` None).  ``trusted``: the receiver would track with this fix.
        Returns what happened: init, accepted, rejected, reinit or bridged."""
        p = self.params
        if z_m is None:
            self.counts["bridged"] += int(self.x is not None)
            return "bridged"
        z = np.asarray(z_m, float)[:2]
        R = np.asarray(cov_m2, float)[:2, :2] + p.fix_floor_m ** 2 * np.eye(2)
        if self.x is None:
            if not trusted:
                return "rejected"
            self.x, self.P = z.copy(), R.copy()
            self.counts["init"] += 1
            return "init"
        S = self.P + R
        nu = z - self.x
        d2 = float(nu @ np.linalg.solve(S, nu))
        if d2 > p.gate_chi2:
            self.rejected_run += int(trusted)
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
