"""WGS84 <-> site ENU, through ECEF (pymap3d, a well-kept pure-python geodesy library)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pymap3d

__all__ = ["Origin", "wgs84_to_enu", "enu_to_wgs84"]


@dataclass(frozen=True)
class Origin:
    """The site origin: WGS84 latitude, longitude (deg) and ellipsoidal height (m)."""

    lat_deg: float
    lon_deg: float
    alt_m: float


def wgs84_to_enu(lat_deg: float, lon_deg: float, alt_m: float, origin: Origin) -> np.ndarray:
    """Geodetic -> ECEF -> local ENU (m) at ``origin``."""
    e, n, u = pymap3d.geodetic2enu(lat_deg, lon_deg, alt_m, origin.lat_deg, origin.lon_deg, origin.alt_m)
    return np.array([e, n, u], float)


def enu_to_wgs84(enu_m, origin: Origin) -> tuple[float, float, float]:
    """Local ENU (m) at ``origin`` -> geodetic (deg, deg, m)."""
    lat, lon, alt = pymap3d.enu2geodetic(float(enu_m[0]), float(enu_m[1]), float(enu_m[2]),
                                         origin.lat_deg, origin.lon_deg, origin.alt_m)
    return float(lat), float(lon), float(alt)
