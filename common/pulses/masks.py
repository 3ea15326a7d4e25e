"""UWB emission masks (average EIRP, dBm per 1 MHz resolution bandwidth).

A mask is a piecewise-constant limit over frequency, described by sorted band
edges and one level per band.  Every breakpoint of the FCC rules is an integer
number of MHz, so a 1 MHz bin ``[k, k+1)`` MHz always lies inside one band.

Units
-----
Frequencies are in hertz.  Limits are EIRP in dBm measured in a 1 MHz
resolution bandwidth (dBm/MHz), as 47 CFR 15.521 prescribes for the average
limit.  :func:`psd_dbm_per_mhz` converts a pulse spectrum to the same unit.

Sources: 47 CFR 15.517 (indoor), 15.519 (hand-held), 15.209 (below 960 MHz).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "Mask",
    "fcc_indoor",
    "fcc_handheld",
    "generic_fcc_like",
    "get_mask",
    "psd_dbm_per_mhz",
    "MASKS",
]

#: 15.209 general limits expressed as EIRP, dBm/MHz (30-88, 88-216, 216-960 MHz).
PART15_209_EIRP_DBM = (-55.2, -51.7, -49.2)


@dataclass(frozen=True)
class Mask:
    """A piecewise-constant spectral mask.

    Parameters
    ----------
    name : str
        Identifier used in reports and on the wire.
    edges_hz : tuple of float
        Increasing band edges, shape (n_bands - 1,).  Band ``i`` covers
        ``[edges_hz[i-1], edges_hz[i])``; band 0 starts at 0 Hz and the last
        band runs to infinity.
    levels_dbm : tuple of float
        Limit in each band (dBm/MHz), shape (n_bands,).
    notches : tuple of (f_lo_hz, f_hi_hz, level_dbm)
        Extra bands where a stricter limit applies (e.g. the GPS bands).
    """

    name: str
    edges_hz: tuple[float, ...]
    levels_dbm: tuple[float, ...]
    notches: tuple[tuple[float, float, float], ...] = field(default=())

    def __post_init__(self) -> None:
        if len(self.levels_dbm) != len(self.edges_hz) + 1:
            raise ValueError("a mask needs exactly one level more than it has edges")
        if any(b <= a for a, b in zip(self.edges_hz, self.edges_hz[1:])):
            raise ValueError("mask edges must be strictly increasing")

    def limit_dbm(self, f_hz: np.ndarray | float) -> np.ndarray:
        """Limit at each frequency (dBm/MHz); a point on an edge takes the upper band."""
        f = np.asarray(f_hz, dtype=float)
        if np.any(f < 0):
            raise ValueError("mask frequencies must be >= 0 Hz")
        idx = np.searchsorted(np.asarray(self.edges_hz), f, side="right")
        out = np.asarray(self.levels_dbm)[idx]
        for lo, hi, lvl in self.notches:
            inside = (f >= lo) & (f < hi)
            out = np.where(inside, np.minimum(out, lvl), out)
        return out

    def limit_mw_per_mhz(self, f_hz: np.ndarray | float) -> np.ndarray:
        """Limit in linear units (mW/MHz)."""
        return 10.0 ** (self.limit_dbm(f_hz) / 10.0)

    def with_low_band(self, level_dbm: float) -> "Mask":
        """The same mask with every band below the first edge set to ``level_dbm``."""
        levels = list(self.levels_dbm)
        levels[0] = level_dbm
        return Mask(self.name, self.edges_hz, tuple(levels), self.notches)


def fcc_indoor(below_960: str = "nesp", gps_notches: bool = False) -> Mask:
    """FCC 47 CFR 15.517 indoor UWB mask.

    Parameters
    ----------
    below_960 : {"nesp", "part15"}
        ``"nesp"`` counts 0-960 MHz at -41.3 dBm/MHz, the convention under
        which the NESP figures of this project are stated.  ``"part15"`` uses the
        15.209 general limits (converted to EIRP) below 960 MHz.
    gps_notches : bool
        Add the 15.517(d) GPS-band limit of -85.3 dBm in 1164-1240 and
        1559-1610 MHz (stated there for a 1 kHz bandwidth; applied here per MHz,
        which is stricter).
    """
    return _fcc(-53.3, -51.3, -51.3, "fcc_indoor", below_960, gps_notches)


def fcc_handheld(below_960: str = "nesp", gps_notches: bool = False) -> Mask:
    """FCC 47 CFR 15.519 hand-held UWB mask (see :func:`fcc_indoor`)."""
    return _fcc(-63.3, -61.3, -61.3, "fcc_handheld", below_960, gps_notches)


def _fcc(l1610: float, l1990: float, l10600: float, name: str, below_960: str,
         gps_notches: bool) -> Mask:
    if below_960 == "nesp":
        edges = (960e6, 1610e6, 1990e6, 3100e6, 10600e6)
        levels = (-41.3, -75.3, l1610, l1990, -41.3, l10600)
    elif below_960 == "part15":
        edges = (88e6, 216e6, 960e6, 1610e6, 1990e6, 3100e6, 10600e6)
        levels = (*PART15_209_EIRP_DBM, -75.3, l1610, l1990, -41.3, l10600)
    else:
        raise ValueError(f"below_960 must be 'nesp' or 'part15', got {below_960!r}")
    notches = ((1164e6, 1240e6, -85.3), (1559e6, 1610e6, -85.3)) if gps_notches else ()
    return Mask(name, edges, levels, notches)


def generic_fcc_like(f_lo_hz: float = 3.1e9, f_hi_hz: float = 10.6e9,
                     in_band_dbm: float = -41.3, out_band_dbm: float = -75.3) -> Mask:
    """A two-level 'FCC-like' mask: one in-band level and one out-of-band level.

    This is the kind of simplified mask the paper designs against (its Fig. 2).
    """
    if not 0 < f_lo_hz < f_hi_hz:
        raise ValueError("need 0 < f_lo_hz < f_hi_hz")
    return Mask("generic_fcc_like", (f_lo_hz, f_hi_hz),
                (out_band_dbm, in_band_dbm, out_band_dbm))


#: Registry of masks by name, for configuration strings.
MASKS = {
    "fcc_indoor": fcc_indoor,
    "fcc_handheld": fcc_handheld,
    "generic_fcc_like": generic_fcc_like,
}


def get_mask(name: str) -> Mask:
    """Look a mask up by name (``fcc_indoor``, ``fcc_handheld``, ``generic_fcc_like``)."""
    try:
        return MASKS[name]()
    except KeyError:
        raise ValueError(f"unknown mask {name!r}; choose one of {sorted(MASKS)}") from None


def psd_dbm_per_mhz(energy_spectrum_v2s2: np.ndarray, prf_hz: float,
                    load_ohm: float = 50.0) -> np.ndarray:
    """Convert a pulse energy spectrum to the EIRP PSD of a pulse train (dBm/MHz).

    The train repeats the pulse at ``prf_hz`` with random +-1 polarity, so it
    has no spectral lines and its one-sided PSD is ``2 * prf * |P(f)|^2 / R``
    (W/Hz), the pulse being the voltage across ``load_ohm`` that an isotropic
    antenna radiates.

    Parameters
    ----------
    energy_spectrum_v2s2 : ndarray
        ``|P(f)|^2`` of the pulse, in V^2 s^2 (P is the Fourier transform in V s).
    prf_hz : float
        Pulse repetition frequency (Hz).
    load_ohm : float
        Reference resistance (ohm).
    """
    w_per_hz = 2.0 * prf_hz * np.asarray(energy_spectrum_v2s2) / load_ohm
    with np.errstate(divide="ignore"):
        return 10.0 * np.log10(w_per_hz * 1e6 / 1e-3)
