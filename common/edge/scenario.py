"""The site scenario: one validated model of everything a site needs, and its TOML loader.

``load_scenario(path)`` reads a TOML file and validates it; errors name the file,
the field and the reason.  ``default_scenario()`` is the embedded default
(``common/data/default_site.toml``): the paper's 6 x 6 x 3 m room near Brest,
four anchors at the upper corners, one robot on a loop across the floor, two
victims, one behind a wooden door and one behind a brick wall.
"""

from __future__ import annotations

import tomllib
from dataclasses import replace
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, PrivateAttr, ValidationError, field_validator, model_validator

from common.edge.pulse_library import load_pulse_set
from common.propagation.channel import C_M_S, IEEE_802_15_4A, Room
from common.estimation.integrity import SiteVolume
from common.propagation.timing import SiteTiming, auto_period_s, site_timing
from common.estimation.bounds import effective_bandwidth_hz
from common.estimation.budget import PathBudget, frame_budget_db, path_budget
from common.edge.geodesy import Origin, wgs84_to_enu
from common.edge.keys import check_id
from common.propagation.radio import RadioConfig
from common.propagation.scene import Scene
from common.emulation.robot_model import RobotEmulator
from common.estimation.params import ReceiverParams
from common.estimation.toa import get_estimator

__all__ = ["ScenarioError", "Scenario", "AnchorSpec", "RobotSpec", "load_scenario", "parse_scenario",
           "default_scenario", "DEFAULT_TOML", "BUILTIN", "robot_points", "tdma_slot_s"]


class ScenarioError(ValueError):
    """A scenario that does not validate; the message names the field and the reason."""


class _M(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class OriginSpec(_M):
    """The site's ENU origin: the room's (0, 0, 0) corner, in WGS84."""

    lat_deg: float = Field(ge=-90, le=90, description="latitude (deg)")
    lon_deg: float = Field(ge=-180, le=180, description="longitude (deg)")
    alt_m: float = Field(ge=-500, le=9000, description="height above the WGS84 ellipsoid (m), not above sea level")


class RoomSpec(_M):
    """The box the image method reflects in: east, north, up from the origin."""

    size_m: tuple[float, float, float] = Field((6.0, 6.0, 3.0), description="east, north, up sides (m), each in (0, 200]")
    reflection: dict[str, float] = Field(default_factory=lambda: {
        "x0": -0.4, "x1": -0.4, "y0": -0.4, "y1": -0.4, "z0": -0.5, "z1": -0.4},
        description="amplitude reflection coefficient of each surface (x0 west wall ... z0 floor, z1 ceiling), "
                    "frequency-flat, in [-1, 1]")

    @field_validator("size_m")
    @classmethod
    def _pos(cls, v):
        if min(v) <= 0 or max(v) > 200:
            raise ValueError("room sides must be in (0, 200] m")
        return v

    @field_validator("reflection")
    @classmethod
    def _refl(cls, v):
        need = {"x0", "x1", "y0", "y1", "z0", "z1"}
        if set(v) != need:
            raise ValueError(f"reflection needs exactly the surfaces {sorted(need)}")
        if any(abs(x) > 1 for x in v.values()):
            raise ValueError("reflection coefficients must be within [-1, 1]")
        return v


class RadioSpec(_M):
    """The physical layer every node of the site shares."""

    fs_hz: float = Field(10e9, ge=5e9, le=100e9, description="receiver sampling rate (Hz): complex samples "
                         "per second in baseband (must cover the 3.1-10.6 GHz band around the carrier), real "
                         "ones in passband (more than twice 10.6 GHz); symbol_period_s * fs_hz must be whole")
    sampling: Literal["baseband", "passband"] = Field("baseband", description="complex I/Q samples around a "
                                                      "carrier (as a real receiver), or real passband samples")
    carrier_hz: float | None = Field(None, gt=0, le=20e9, description="baseband carrier (Hz); default: the "
                                     "band's centre rounded to whole cycles per symbol")
    symbol_period_s: float | Literal["auto"] = Field("auto", description="symbol period Ts (s), in "
                                                     "(10 ns, 1 us], or \"auto\": the shortest on a 10 ns grid "
                                                     "that holds the guard, the site's longest anchor-robot link "
                                                     "and its multipath tail (a shorter one is refused)")
    n_symbols: int = Field(32, ge=8, le=1024, description="training symbols per frame (pair-coded)")
    channel_model: str = Field("CM1", description="IEEE 802.15.4a diffuse multipath: CM1-CM8, or none")
    diffuse_to_direct_db: float = Field(-3.0, ge=-40, le=10, description="diffuse energy over the direct "
                                        "path's (dB)")
    snr_1m_db: float = Field(50.0, ge=-10, le=120, description="link budget: Es/N0 per symbol of a clear "
                             "direct path at 1 m (dB); with the plan known, the robot also reads from it "
                             "which links behind the plan's walls it can judge (docs/detection.md)")
    estimator: str = Field("dt_leading_edge", description="ToA estimator: a registered name (dirty_template, "
                           "dirty_template_da, dt_leading_edge, dt_leading_edge_ml, matched_filter) or "
                           "package.module:factory")

    @field_validator("channel_model")
    @classmethod
    def _cm(cls, v):
        if v != "none" and v not in IEEE_802_15_4A:
            raise ValueError(f"channel_model must be one of {sorted(IEEE_802_15_4A)} or 'none'")
        return v

    @field_validator("estimator")
    @classmethod
    def _estimator(cls, v):
        get_estimator(v)                  # raises ValueError with the reason
        return v

    @field_validator("symbol_period_s")
    @classmethod
    def _period(cls, v):
        if v != "auto" and not 10e-9 < v <= 1e-6:
            raise ValueError("symbol_period_s must be in (1e-08, 1e-06] s, or \"auto\"")
        return v

    @model_validator(mode="after")
    def _whole(self):
        if self.symbol_period_s == "auto":
            return self                   # resolved by the scenario, which knows the site
        ns = self.symbol_period_s * self.fs_hz
        if abs(ns - round(ns)) > 1e-6:
            raise ValueError("symbol_period_s * fs_hz must be a whole number of samples")
        self.config()                     # the radio's own checks (band coverage, carrier cycles)
        return self

    def config(self) -> RadioConfig:
        if self.symbol_period_s == "auto":
            raise ValueError("the symbol period is still \"auto\": take the radio of a validated Scenario")
        return RadioConfig(fs_hz=self.fs_hz, symbol_period_s=self.symbol_period_s, n_symbols=self.n_symbols,
                           channel_model=self.channel_model, diffuse_to_direct_db=self.diffuse_to_direct_db,
                           sampling=self.sampling, carrier_hz=self.carrier_hz)


class TimingSpec(_M):
    """When the anchors transmit."""

    mode: Literal["tdma", "simultaneous"] = Field("tdma", description="tdma: each anchor in its own slot; "
                                                  "simultaneous: all at once, told apart by their pulses")
    rate_hz: float = Field(10.0, gt=0, le=100, description="epochs per second (Hz)")


class AnchorSpec(_M):
    """A reference node at a known GPS position (``[[anchors]]``, one table each)."""

    id: str = Field(description="1-64 characters of A-Z a-z 0-9 _ . -, unique")
    lat_deg: float = Field(ge=-90, le=90, description="latitude (deg)")
    lon_deg: float = Field(ge=-180, le=180, description="longitude (deg)")
    alt_m: float = Field(description="height above the WGS84 ellipsoid (m); within 1 km of the origin")
    pulse: int = Field(ge=0, lt=8, description="index of its pulse in the site's orthogonal set")
    slot: int | None = Field(None, ge=0, le=1000, description="TDMA slot (default: the pulse index); unique "
                             "in TDMA mode")
    gps_sigma_m: float = Field(0.0, ge=0, le=10, description="standard deviation of the error of the "
                               "position it announces (m)")

    @field_validator("id")
    @classmethod
    def _id(cls, v):
        return check_id(v, "anchor id")


class RobotSpec(_M):
    """A rescue robot (``[[robots]]``, one table each; at least one)."""

    id: str = Field(description="1-64 characters of A-Z a-z 0-9 _ . -, unique")
    path: tuple[tuple[float, float], ...] = Field(min_length=2, description="floor polyline [[east, north], "
                                                  "...] (m), inside the room")
    speed_m_s: float = Field(0.3, gt=0, le=5, description="speed along the path (m/s)")
    height_m: float = Field(0.1, ge=0, le=2, description="antenna height (m), known to the receiver")
    clock_offset_s: float = Field(3e-9, ge=-20e-9, le=20e-9, description="true clock offset at start (s), "
                                  "unknown to the receiver")
    # acquisition is tested to +-0.5 ppm
    clock_drift: float = Field(0.05e-6, ge=-0.5e-6, le=0.5e-6, description="true clock drift (s/s)")
    loop: bool = Field(True, description="start the path again at its end (else stop there)")

    @field_validator("id")
    @classmethod
    def _id(cls, v):
        return check_id(v, "robot id")


def tdma_slot_s(n_symbols: int, symbol_period_s: float) -> float:
    """Length of one TDMA slot: the frame (symbols plus one of tail) and one symbol of guard, in whole ns."""
    return round((n_symbols + 2) * symbol_period_s * 1e9) * 1e-9


def robot_points(robot: "RobotSpec", step_m: float = 0.1) -> np.ndarray:
    """Antenna positions along a robot's path every ``step_m`` (shape (n, 3), site ENU)."""
    pts = np.asarray(robot.path, float)
    if robot.loop and not np.allclose(pts[0], pts[-1]):
        pts = np.vstack([pts, pts[:1]])
    out = [pts[:1]]
    for p0, p1 in zip(pts[:-1], pts[1:]):
        n = max(1, int(np.ceil(np.linalg.norm(p1 - p0) / step_m)))
        out.append(p0 + (p1 - p0) * (np.arange(1, n + 1) / n)[:, None])
    xy = np.vstack(out)
    return np.c_[xy, np.full(len(xy), robot.height_m)]


@lru_cache(maxsize=1)
def _pulse_duration_s() -> float:
    return load_pulse_set(8).basis.duration_s


def _beta_hz(cfg: RadioConfig) -> float:
    """Effective bandwidth of the shipped pulses as the receiver's samples hold them."""
    f = cfg.kept_band()
    return effective_bandwidth_hz(f, np.abs(load_pulse_set(8).spectrum(f)[0] * cfg.front_end.response(f)) ** 2)


class Scenario(_M):
    """A site file (TOML): top-level keys and tables."""

    _timing: SiteTiming | None = PrivateAttr(None)

    site_id: str = Field("demo", description="the site's id in every Zenoh key (uwb/<site>/...)")
    origin: OriginSpec = Field(description="the ENU origin ([origin] table)")
    room: RoomSpec = Field(RoomSpec(), description="[room] table")
    radio: RadioSpec = Field(RadioSpec(), description="[radio] table")
    timing: TimingSpec = Field(TimingSpec(), description="[timing] table")
    anchors: tuple[AnchorSpec, ...] = Field((), description="[[anchors]] tables")
    robots: tuple[RobotSpec, ...] = Field(min_length=1, description="[[robots]] tables")
    scene: Scene = Field(Scene(), description="walls, doors and bodies: [[scene.slabs]] and [[scene.bodies]]")
    plan: Literal["known", "none"] = Field("known", description="known: the robots know the site's walls and "
                                           "doors (its building plan: every slab not of kind rubble) and judge "
                                           "each link against what they do to it; none: every link is judged "
                                           "against free space")

    @field_validator("site_id")
    @classmethod
    def _site(cls, v):
        return check_id(v, "site id")

    @model_validator(mode="after")
    def _consistent(self):
        ids = [a.id for a in self.anchors]
        dup = {i for i in ids if ids.count(i) > 1}
        if dup:
            raise ValueError(f"anchor ids must be unique; repeated: {sorted(dup)}")
        rids = [r.id for r in self.robots]
        if len(set(rids)) != len(rids):
            raise ValueError("robot ids must be unique")
        if self.timing.mode == "tdma":
            slots = [a.pulse if a.slot is None else a.slot for a in self.anchors]
            if len(set(slots)) != len(slots):
                raise ValueError("in TDMA mode every anchor needs its own slot (slot, or else pulse)")
        if self.timing.mode == "simultaneous":
            pulses = [a.pulse for a in self.anchors]
            if len(set(pulses)) != len(pulses):
                raise ValueError("in simultaneous mode every anchor needs its own pulse index")
        o = self.origin_()
        size = np.asarray(self.room.size_m)
        for a in self.anchors:
            enu = wgs84_to_enu(a.lat_deg, a.lon_deg, a.alt_m, o)
            if np.linalg.norm(enu) > 1000:
                raise ValueError(f"anchor {a.id} is {np.linalg.norm(enu):.0f} m from the site origin (max 1 km)")
        for r in self.robots:
            for x, y in r.path:
                if not (0 <= x <= size[0] and 0 <= y <= size[1]):
                    raise ValueError(f"robot {r.id} path point ({x}, {y}) is outside the room")
        self._resolve_timing()
        return self

    def _resolve_timing(self) -> None:
        """Derive the symbol period (``"auto"``) or check the one given, and the TDMA plan."""
        radio = self.radio
        given = None if radio.symbol_period_s == "auto" else float(radio.symbol_period_s)
        t = self.timing_for(given)
        if given is not None and given < t.min_symbol_period_s - 1e-12:
            raise ValueError(f"radio.symbol_period_s = {given:g} s is too short for this site: it needs at least "
                             f"{t.min_symbol_period_s * 1e9:.1f} ns (guard {t.guard_s * 1e9:.0f} ns + longest "
                             f"anchor-robot link {t.longest_link_m:.1f} m + multipath tail {t.tail_s * 1e9:.1f} ns), "
                             f"else links wrap around the symbol and read {C_M_S * given:.0f} m short; set it to "
                             f"{auto_period_s(t.min_symbol_period_s, radio.fs_hz):g} or to \"auto\"")
        if given is None:
            try:
                resolved = RadioSpec.model_validate({**radio.model_dump(), "symbol_period_s": t.symbol_period_s})
            except ValidationError as exc:
                raise ValueError(f"radio: the automatic symbol period {t.symbol_period_s * 1e9:.0f} ns does not "
                                 f"fit the radio: {exc.errors()[0]['msg']}") from None
            object.__setattr__(self, "radio", resolved)
        if self.timing.mode == "tdma" and self.anchors:
            slots = 1 + max(a.pulse if a.slot is None else a.slot for a in self.anchors)
            slot_s = tdma_slot_s(self.radio.n_symbols, t.symbol_period_s)
            if slots * slot_s >= 1 / self.timing.rate_hz:
                raise ValueError(f"timing: {slots} TDMA slots of {slot_s * 1e6:.2f} us do not fit in the "
                                 f"{1e3 / self.timing.rate_hz:g} ms epoch; lower timing.rate_hz or radio.n_symbols")
        object.__setattr__(self, "_timing", t)

    def timing_for(self, symbol_period_s: float | None = None, extra_anchors_m=None) -> SiteTiming:
        """The site's timing (:mod:`common.propagation.timing`) for its anchors (and ``extra_anchors_m``),
        its robots' paths and its room; without anchors, the room's corners stand for them."""
        anchors = [self.anchor_enu(a) for a in self.anchors]
        if extra_anchors_m is not None:
            anchors += list(np.asarray(extra_anchors_m, float).reshape(-1, 3))
        if not anchors:
            lo, hi = np.zeros(3), np.asarray(self.room.size_m, float)
            anchors = [np.where(np.array([i & 1, i & 2, i & 4]) > 0, hi, lo) for i in range(8)]
        points = np.vstack([robot_points(r) for r in self.robots])
        cm = None if self.radio.channel_model == "none" else IEEE_802_15_4A[self.radio.channel_model]
        return site_timing(np.array(anchors), points, self.room_(), cm, self.radio.diffuse_to_direct_db,
                           ReceiverParams().guard_s, _pulse_duration_s(), self.radio.fs_hz, symbol_period_s)

    @property
    def site_timing(self) -> SiteTiming:
        """The timing the site was validated with (derived symbol period, tail, acquisition grid)."""
        return self._timing

    def site_volume(self):
        """Where an anchor of this site can plausibly stand (:class:`common.estimation.integrity.SiteVolume`):
        near its floor and top, and within the longest link the symbol period holds of the robots' paths."""
        return SiteVolume.of(0.0, float(self.room.size_m[2]), np.vstack([robot_points(r) for r in self.robots]),
                             self._timing.max_link_m)

    def budget(self, step_m: float = 0.25) -> dict[str, PathBudget]:
        """Each robot's link budget along its path (:mod:`common.estimation.budget`)."""
        anchors = np.array([self.anchor_enu(a) for a in self.anchors]).reshape(-1, 3)
        cfg = self.radio.config()
        f = np.linspace(cfg.front_end.f_lo_hz, cfg.front_end.f_hi_hz, 16)
        return {r.id: path_budget(anchors, robot_points(r, step_m), self.scene, self.radio.snr_1m_db,
                                  self.radio.n_symbols, f, _beta_hz(cfg), known_height=True)
                for r in self.robots}

    def warnings(self) -> list[str]:
        """What a user should know before running the site: timing, link budget, geometry."""
        out = []
        if len(self.anchors) < 4:
            out.append(f"{len(self.anchors)} anchors: a fix at known height needs 3, and 4 to check it")
        elif self.anchors:
            for rid, b in self.budget().items():
                if b.fixable_fraction < 0.99 or b.peb_p95_m > 0.02:
                    out.append(f"robot {rid}: {b.describe()}")
        return out

    def receiver_params(self) -> ReceiverParams:
        """The shipped receiver with the acquisition grid of this site's timing and its link
        budget (which links behind the plan's walls can be judged)."""
        t = self._timing
        return replace(ReceiverParams(), acquisition_step_symbols=t.acquisition_step_symbols,
                       acquisition_steps=t.acquisition_steps,
                       budget_1m_db=float(frame_budget_db(self.radio.snr_1m_db, self.radio.n_symbols)))

    def origin_(self) -> Origin:
        return Origin(self.origin.lat_deg, self.origin.lon_deg, self.origin.alt_m)

    def room_(self) -> Room:
        return Room(tuple(self.room.size_m), (0.0, 0.0, 0.0), dict(self.room.reflection))

    def emulator(self, robot: RobotSpec, rng: np.random.Generator, detector,
                 params: ReceiverParams | None = None, plan: Scene | None | str = "site") -> RobotEmulator:
        """The emulated robot ``robot`` of this site (its path, clock and radio) with ``detector``
        (``params``: the receiver's tuning, default :meth:`receiver_params`; ``plan``: the
        walls and doors the robot believes in, default the site's own when its ``plan`` is
        known; a bench passes a wrong one to see what a plan out of date costs)."""
        params = self.receiver_params() if params is None else params
        if isinstance(plan, str):
            plan = self.scene.plan() if self.plan == "known" else None
        return RobotEmulator(robot.path, robot.speed_m_s, robot.height_m, robot.loop, self.radio.config(),
                             self.room_(), self.scene, robot.clock_offset_s, robot.clock_drift,
                             self.radio.snr_1m_db, self.radio.estimator, rng, detector, params,
                             plan=plan)

    def anchor_enu(self, anchor: AnchorSpec) -> np.ndarray:
        return wgs84_to_enu(anchor.lat_deg, anchor.lon_deg, anchor.alt_m, self.origin_())


def _format(exc: ValidationError, source: str) -> str:
    lines = [f"{source}: invalid scenario"]
    for e in exc.errors()[:10]:
        where = ".".join(str(p) for p in e["loc"]) or "(top level)"
        lines.append(f"  {where}: {e['msg']}")
    return "\n".join(lines)


def parse_scenario(text: str, source: str = "<scenario>") -> Scenario:
    """Validate TOML text; raise :class:`ScenarioError` naming the field and the reason."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: not valid TOML: {exc}") from None
    try:
        return Scenario.model_validate(data)
    except ValidationError as exc:
        raise ScenarioError(_format(exc, source)) from None


#: Built-in sites by name (package data): ``run_site.py building``, ``--scenario building``.
BUILTIN = {"default": "default_site.toml", "building": "building_site.toml"}


def load_scenario(path: str | Path) -> Scenario:
    """A scenario file, or a built-in site by name (:data:`BUILTIN`) when no such file exists."""
    p = Path(path)
    if str(path) in BUILTIN and not p.exists():
        name = BUILTIN[str(path)]
        return parse_scenario(resources.files("common").joinpath("data", name).read_text(), f"(built-in {path})")
    try:
        text = p.read_text()
    except OSError as exc:
        raise ScenarioError(f"{p}: cannot read scenario: {exc.strerror}") from None
    return parse_scenario(text, str(p))


DEFAULT_TOML = "default_site.toml"


def default_scenario() -> Scenario:
    text = resources.files("common").joinpath("data", DEFAULT_TOML).read_text()
    return parse_scenario(text, f"(embedded {DEFAULT_TOML})")
