"""The core of the emulator and its edge.

Core packages (pure: numpy in, numpy out, no I/O; ``tests/common/test_purity.py``):

- :mod:`common.pulses` -- the anchors' UWB pulses (the paper's pulse-design section).
- :mod:`common.propagation` -- what happens between an anchor and the robot: channel,
  walls, bodies, the radio front end (the paper's section on the signal and its environment).
- :mod:`common.estimation` -- times of arrival, position and clock bias, and the robot's
  receiver chain that ties them together (the paper's two-step positioning section).
- :mod:`common.detection` -- human detection per link and the fusion of detections into
  victims (the paper's human-detection part and the command center's job).
- :mod:`common.emulation` -- the emulated robot: motion, true clock and synthesized captures.

Edge package: :mod:`common.edge` -- messages, encoding, Zenoh keys and sessions, scenario and
model files, geodesy, the command-line pulse designer.
"""
