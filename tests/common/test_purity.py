"""The pure core imports no I/O, messaging or clock modules (STYLE.md, layer 1)."""

import ast
from pathlib import Path

import pytest

CORE = ["masks", "bspline", "spectrum", "pulse_design", "classic_pulses", "channel", "toa",
        "position", "bounds", "radio", "materials", "body", "scene", "detection", "fusion", "receiver",
        "robot_model"]
FORBIDDEN = {"zenoh", "msgpack", "time", "datetime", "os", "pathlib", "socket", "sqlite3",
             "subprocess", "logging", "json", "io", "random", "threading"}
ROOT = Path(__file__).resolve().parents[2] / "common"


@pytest.mark.parametrize("module", CORE)
def test_core_module_imports_nothing_impure(module):
    tree = ast.parse((ROOT / f"{module}.py").read_text())
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    assert not (names & FORBIDDEN), f"{module} imports {names & FORBIDDEN}"
