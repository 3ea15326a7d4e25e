"""Every wire message of the site: one frozen pydantic model each (docs/protocol.md).

Payloads are msgpack maps of these fields (see :mod:`common.edge.codec`); every map
carries ``v``, the schema version, and unknown fields are rejected.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from common.edge.keys import check_id

__all__ = ["SCHEMA_VERSION", "Announce", "TxEvent", "Fix", "Detection", "Truth", "AnchorTruth", "Control",
           "IntegrityWarning", "WARNING_KINDS", "RobotStatus", "VictimOut", "RobotOut", "AnchorOut", "WarningOut"]

SCHEMA_VERSION = 5

Vec3 = tuple[float, float, float]
Mat3 = tuple[Vec3, Vec3, Vec3]


class _Msg(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)
    v: Literal[5] = SCHEMA_VERSION


class Announce(_Msg):
    """An anchor's identity, position and pulse.  Key ``uwb/<site>/anchor/<id>/announce``."""

    site: str
    anchor_id: str
    lat_deg: float = Field(ge=-90, le=90)
    lon_deg: float = Field(ge=-180, le=180)
    alt_m: float
    enu_m: Vec3
    gps_sigma_m: float = Field(0.0, ge=0)
    pulse_index: int = Field(ge=0)
    pulse_order: int = Field(ge=2, le=10)
    pulse_knot_s: float = Field(gt=0)
    pulse_coefficients: tuple[float, ...] = Field(min_length=2, max_length=256)
    code_seed: int
    period_s: float = Field(gt=0)
    tx_gain: float = Field(1.0, gt=0)
    tx_energy_j: float = Field(gt=0)

    @field_validator("site", "anchor_id")
    @classmethod
    def _ids(cls, v):
        return check_id(v)


class TxEvent(_Msg):
    """One frame transmission.  Key ``uwb/<site>/anchor/<id>/tx``.

    ``t_tx_ns`` is the GPS time of the frame's first symbol in integer
    nanoseconds (exact); ``epoch`` counts periods since GPS time 0.
    """

    anchor_id: str
    seq: int = Field(ge=0)
    epoch: int = Field(ge=0)
    t_tx_ns: int = Field(ge=0)


class Fix(_Msg):
    """A position fix.  Key ``uwb/<site>/robot/<id>/fix``."""

    robot_id: str
    t: float
    epoch: int
    t_tx_ns: int
    enu_m: Vec3
    lat_deg: float
    lon_deg: float
    alt_m: float
    cov_m2: Mat3
    bias_m: float
    anchors: tuple[str, ...]
    residuals_m: tuple[float, ...]
    excluded: tuple[str, ...] = ()
    #: why each excluded anchor was left out, in the order of ``excluded``: "inconsistent"
    #: (its range disagreed with the others: a wild or blocked link), "body" (the
    #: detector called it one) or "attenuated" (as through a wall)
    excluded_why: tuple[str, ...] = ()
    estimator: str
    solver: str
    #: the tracked estimate (odometry fused with the fixes), its covariance and what the
    #: filter did with this fix: init, accepted, rejected (the motion ruled it out), reinit
    track_enu_m: Vec3 | None = None
    track_cov_m2: Mat3 | None = None
    track_event: str = ""
    #: live anchors the robot's integrity checks hold out of every fix, and why (one of
    #: WARNING_KINDS each)
    held_out: tuple[str, ...] = ()
    held_out_why: tuple[str, ...] = ()
    #: how many Detection messages of this epoch the robot published before this fix
    #: (the command center stores a fix and its detections in one transaction)
    n_detections: int = Field(0, ge=0, le=256)
    #: the epoch of the robot's previous fix (-1: none in its journal): a chain through
    #: every fix, so that the command center sees a fix it never received and fetches it
    prev_fix_epoch: int = Field(-1, ge=-1)

    @model_validator(mode="after")
    def _why(self):
        if self.excluded_why and len(self.excluded_why) != len(self.excluded):
            raise ValueError("excluded_why needs one reason per excluded anchor")
        if len(self.held_out_why) != len(self.held_out):
            raise ValueError("held_out_why needs one reason per held-out anchor")
        return self


class Detection(_Msg):
    """One link's body verdict.  Key ``uwb/<site>/robot/<id>/detection``."""

    robot_id: str
    t: float
    epoch: int
    anchor_id: str
    anchor_enu_m: Vec3
    robot_enu_m: Vec3
    robot_cov_m2: Mat3
    excess_att_db: float
    phase_nl_rad: float
    excess_delay_m: float | None        # None: not observed (the fix had no link to spare)
    confidence: float = Field(ge=0, le=1)
    human: bool                       # called a body (only ever on a judged link)
    peak_ratio_db: float = 0.0        # added after schema 1 was published: optional
    #: schema 4: False where the plan's walls and doors put the direct path under the link
    #: budget's receivable threshold (the receiver sees a ray round them): no verdict
    judged: bool = True


class Truth(_Msg):
    """Emulator only: the robot's true pose at an epoch.  Key ``uwb/<site>/robot/<id>/truth``."""

    robot_id: str
    epoch: int
    enu_m: Vec3


class AnchorTruth(_Msg):
    """Emulator only: where an anchor with an emulated fault really stands, and how late it
    really transmits against the time it stamps.  Key ``uwb/<site>/anchor/<id>/truth``."""

    anchor_id: str
    enu_m: Vec3
    clock_offset_ns: float = Field(0.0, ge=-1e6, le=1e6)


#: what an integrity warning says (common.estimation.integrity)
WARNING_KINDS = ("outside_volume", "moved", "duplicate", "ranges", "clock_jump", "unidentified", "cleared")


class IntegrityWarning(_Msg):
    """An anchor-integrity event seen by a robot, said once.  Key ``uwb/<site>/robot/<id>/warning``.

    ``anchor_id`` is "" when the links disagree and no anchor can be named;
    ``excluded`` says whether the anchor is now out of the robot's fixes."""

    robot_id: str
    t: float
    anchor_id: str = ""
    kind: Literal[WARNING_KINDS]
    excluded: bool
    detail: str = Field(max_length=500)

    @field_validator("anchor_id")
    @classmethod
    def _aid(cls, v):
        return v if v == "" else check_id(v)


class RobotStatus(_Msg):
    """A robot's real-time margin over its last report window (``robot.schedule.Margin``),
    every window (10 s by default).  Key ``uwb/<site>/robot/<id>/status``.

    ``lost``: epochs dropped late or superseded; ``busy``: the share of the window its main
    thread was on a core; the epoch times (ms, processing start to end) are None in a window
    without an epoch; ``overloaded``: it lost more than 1 % of the window's epochs."""

    robot_id: str
    t: float
    window_s: float = Field(gt=0)
    period_s: float = Field(gt=0)
    processed: int = Field(ge=0)
    lost: int = Field(ge=0)
    busy: float = Field(ge=0, le=1)
    epoch_ms_median: float | None = Field(None, ge=0)
    epoch_ms_p95: float | None = Field(None, ge=0)
    epoch_ms_max: float | None = Field(None, ge=0)
    overloaded: bool

    @field_validator("robot_id")
    @classmethod
    def _rid(cls, v):
        return check_id(v)

    @model_validator(mode="after")
    def _order(self):
        times = (self.epoch_ms_median, self.epoch_ms_p95, self.epoch_ms_max)
        given = [t is not None for t in times]
        if any(given) != all(given) or all(given) != (self.processed > 0):
            raise ValueError("epoch times are given exactly when epochs were processed")
        if all(given) and not times[0] <= times[1] <= times[2]:
            raise ValueError("epoch times must be median <= p95 <= max")
        return self

    @property
    def lost_fraction(self) -> float:
        n = self.processed + self.lost
        return self.lost / n if n else 0.0


class Control(_Msg):
    """A command to an anchor.  Key ``uwb/<site>/anchor/<id>/control``."""

    cmd: Literal["stop"]


class VictimOut(_Msg):
    id: int
    enu_m: Vec3
    lat_deg: float
    lon_deg: float
    alt_m: float
    sigma_m: float
    detections: int
    first_seen: float
    last_seen: float


class RobotOut(_Msg):
    robot_id: str
    epoch: int
    t: float
    enu_m: Vec3
    lat_deg: float
    lon_deg: float
    alt_m: float
    fixes: int
    anchors: tuple[str, ...]
    alive: bool
    #: its last real-time status (schema 5): the window's main-thread share, lost share, an
    #: epoch's 95th percentile (ms), whether it was an overload; None before the first
    busy: float | None = None
    lost_fraction: float | None = None
    epoch_ms_p95: float | None = None
    overloaded: bool | None = None


class AnchorOut(_Msg):
    anchor_id: str
    lat_deg: float
    lon_deg: float
    alt_m: float
    enu_m: Vec3
    pulse_index: int
    alive: bool
    #: the latest integrity warning a robot gave about it ("" if none, or cleared since)
    warning: str = ""


class WarningOut(_Msg):
    robot_id: str
    t: float
    anchor_id: str
    kind: str
    excluded: bool
    detail: str

