"""What happens between an anchor's antenna and the robot's samples.

Implements the paper's section on the signal and its environment, and what the
emulator needs beyond it:

- ``channel`` -- image-method rooms, IEEE 802.15.4a diffuse multipath, clocks, noise.
- ``materials`` -- ITU-R P.2040 permittivities, the transmission and reflection of walls, doors and stacks.
- ``body`` -- the human body's tissue (Cole-Cole) and diffraction around it.
- ``scene`` -- walls, doors, rubble and bodies placed in a site; the response along a path; the slabs'
  reflections; the site's plan.
- ``radio`` -- the radio configuration, link synthesis and the received frame.
- ``timing`` -- the symbol period, capture window and acquisition grid a site needs.
"""
