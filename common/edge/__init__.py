"""The edge: everything that touches the network, files or the clock.

- ``keys`` -- the Zenoh key expressions of a site and the parser of liveliness keys.
- ``messages`` -- the pydantic wire messages; ``codec`` -- their msgpack encoding.
- ``bus`` -- Zenoh sessions, declarations and the inbox a node drains.
- ``node_util`` -- logging, stop signals, GPS time, the node's scenario loading.
- ``geodesy`` -- WGS84 <-> ENU (pymap3d).
- ``scenario`` -- the site file (TOML), its validation, its derived timing and link budget.
- ``site_generator`` -- generated sites (buildings, anchors outside, victims, rubble, robots) as TOML.
- ``pulse_library`` -- the shipped pulse sets; ``detector_file`` -- detector models as JSON.
- ``pulse_cli`` -- ``uwb-design-pulses``.
"""
