"""The anchors' UWB pulses: spectral masks, B-spline bases, spectra, pulse design.

Implements the paper's pulse-design section: each anchor broadcasts its own
combination of B-spline pulses under the FCC indoor mask, the combinations
mutually orthogonal so that a receiver tells the anchors apart.

- ``masks`` -- FCC (and other) emission masks, in EIRP dBm/MHz.
- ``bspline`` -- the B-spline basis and the spectrum of a coefficient vector.
- ``spectrum`` -- power spectral density of a pulse train against a mask.
- ``pulse_design`` -- the orthogonal pulse sets (linear programming per pulse).
- ``classic_pulses`` -- Gaussian derivatives and modified Hermite pulses to compare with.
"""
