"""Every Zenoh key expression of the site (docs/protocol.md).  All live under ``uwb/<site>/``."""

from __future__ import annotations

import re

__all__ = ["ROLES", "check_id", "alive", "alive_all", "announce", "tx", "control", "fix", "detection",
           "truth", "anchor_truth", "warning", "status", "history", "cc", "CC_QUERIES", "parse_id", "parse_alive"]

ROLES = ("anchor", "robot", "cc")
_ID = re.compile(r"^[A-Za-z0-9_.-]{1,64}$")


def check_id(value: str, what: str = "id") -> str:
    """Site and node ids: 1-64 characters of ``[A-Za-z0-9_.-]`` (no key-expression wildcards)."""
    if not isinstance(value, str) or not _ID.match(value):
        raise ValueError(f"invalid {what} {value!r}: use 1-64 characters from A-Z a-z 0-9 _ . -")
    return value


def _node(node_id: str) -> str:
    """A node id segment, or the ``*`` wildcard of a subscription."""
    return node_id if node_id == "*" else check_id(node_id)


def _base(site: str) -> str:
    return f"uwb/{check_id(site, 'site id')}"


def alive(site: str, role: str, node_id: str) -> str:
    """Liveliness token of a node: ``uwb/<site>/alive/<role>/<id>``."""
    if role not in ROLES:
        raise ValueError(f"role must be one of {ROLES}")
    return f"{_base(site)}/alive/{role}/{check_id(node_id)}"


def alive_all(site: str, role: str = "*") -> str:
    return f"{_base(site)}/alive/{role}/*"


def announce(site: str, anchor_id: str = "*") -> str:
    return f"{_base(site)}/anchor/{_node(anchor_id)}/announce"


def tx(site: str, anchor_id: str = "*") -> str:
    return f"{_base(site)}/anchor/{_node(anchor_id)}/tx"


def control(site: str, anchor_id: str) -> str:
    return f"{_base(site)}/anchor/{check_id(anchor_id)}/control"


def fix(site: str, robot_id: str = "*") -> str:
    return f"{_base(site)}/robot/{_node(robot_id)}/fix"


def detection(site: str, robot_id: str = "*") -> str:
    return f"{_base(site)}/robot/{_node(robot_id)}/detection"


def truth(site: str, robot_id: str = "*") -> str:
    """Emulator-only: the robot's true pose, for the launcher's error display."""
    return f"{_base(site)}/robot/{_node(robot_id)}/truth"


def anchor_truth(site: str, anchor_id: str = "*") -> str:
    """Emulator-only: where an anchor really stands and how late it really transmits
    (published by an anchor started with an emulated fault), for the robots' front ends."""
    return f"{_base(site)}/anchor/{_node(anchor_id)}/truth"


def warning(site: str, robot_id: str = "*") -> str:
    """A robot's anchor-integrity warnings."""
    return f"{_base(site)}/robot/{_node(robot_id)}/warning"


def status(site: str, robot_id: str = "*") -> str:
    """A robot's real-time status (its margin, every report window)."""
    return f"{_base(site)}/robot/{_node(robot_id)}/status"


def history(site: str, robot_id: str = "*") -> str:
    """Queryable of a robot's recent fixes and detections (``?since=<epoch>``)."""
    return f"{_base(site)}/robot/{_node(robot_id)}/history"


CC_QUERIES = ("victims", "robots", "anchors", "warnings")


def cc(site: str, what: str) -> str:
    if what not in CC_QUERIES:
        raise ValueError(f"cc queryables are {', '.join(CC_QUERIES)}")
    return f"{_base(site)}/cc/{what}"


def parse_id(key: str, position: int = 3) -> str:
    """The node id inside a key such as ``uwb/<site>/anchor/<id>/tx`` (segment 3)."""
    parts = str(key).split("/")
    if len(parts) <= position:
        raise ValueError(f"key {key!r} has no segment {position}")
    return parts[position]


def parse_alive(key: str) -> tuple[str, str, str]:
    """``(site, role, id)`` of a liveliness key ``uwb/<site>/alive/<role>/<id>``;
    ``ValueError`` for any other key, an unknown role or an invalid id."""
    parts = str(key).split("/")
    if len(parts) != 5 or parts[0] != "uwb" or parts[2] != "alive":
        raise ValueError(f"{key!r} is not a liveliness key uwb/<site>/alive/<role>/<id>")
    site, role, node_id = parts[1], parts[3], parts[4]
    if role not in ROLES:
        raise ValueError(f"{key!r}: unknown role {role!r}")
    return check_id(site, "site id"), role, check_id(node_id)
