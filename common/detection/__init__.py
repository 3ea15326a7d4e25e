"""Is a body on this link, and where are the victims?

Implements the paper's human-detection part (a body attenuates a link strongly
and bends its phase; doors and walls attenuate less and keep it linear) and
the command center's fusion of many links' calls into victims.

- ``detector`` -- a link's transfer function, its four features and the likelihood test.
- ``fusion`` -- the shadow-grid fusion of detections into victim positions.
"""
