"""The emulated robot, apart from its receiver.

- ``frontend`` -- the frames a robot at a true pose receives through the site
  (:func:`simulate_epoch`): the emulation's only view of the truth.
- ``robot_model`` -- :class:`RobotEmulator`: motion along a path, the true clock,
  acquisition, and the receiver chain run on the synthesized frames.
"""
