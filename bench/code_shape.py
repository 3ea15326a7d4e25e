"""The longest functions of the project: lines, parameters and nested functions.

    python bench/code_shape.py --json out/code_shape.json [--root DIR] [--top 10]

A measure of how readable the code that carries the physics is: one number per
function, comparable across commits (run it on a checkout of another commit with
``--root``).
"""

from __future__ import annotations

import argparse
import ast
import json
import sys
from pathlib import Path

FOLDERS = ("common", "anchors", "robot", "command_center", "deploy")


def functions(root: Path):
    for folder in FOLDERS:
        for path in sorted((root / folder).rglob("*.py")):
            tree = ast.parse(path.read_text())
            for node in ast.walk(tree):
                if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    a = node.args
                    params = len(a.posonlyargs) + len(a.args) + len(a.kwonlyargs) + bool(a.vararg) + bool(a.kwarg)
                    nested = sum(isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
                                 for n in ast.walk(node) if n is not node)
                    yield {"function": f"{path.relative_to(root)}::{node.name}", "lines": node.end_lineno - node.lineno + 1,
                           "parameters": params, "nested_functions": nested}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", type=Path, required=True)
    ap.add_argument("--root", type=Path, default=Path(__file__).resolve().parents[1])
    ap.add_argument("--top", type=int, default=10)
    args = ap.parse_args(argv)
    rows = sorted(functions(args.root), key=lambda r: -r["lines"])
    out = {"root": str(args.root), "functions": len(rows), "longest": rows[:args.top],
           "most_parameters": sorted(rows, key=lambda r: -r["parameters"])[:args.top]}
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(out, indent=1))
    for r in rows[:args.top]:
        print(f"{r['lines']:5d} lines {r['parameters']:3d} params {r['nested_functions']:3d} nested  {r['function']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
