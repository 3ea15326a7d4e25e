"""The site-file reference, generated from the scenario's pydantic models.

    python -m common.edge.scenario_reference > docs/scenario.md

Every field of :class:`common.edge.scenario.Scenario` and of the tables inside
it, with its type, range, default and description, so that the reference cannot
drift from what the loader accepts (``tests/common/test_scenario_reference.py``
checks that ``docs/scenario.md`` is this output).
"""

from __future__ import annotations

import sys
import typing

import annotated_types as at
from pydantic import BaseModel
from pydantic_core import PydanticUndefined

from common.edge.scenario import Scenario

__all__ = ["reference_markdown"]

HEADER = """# Site file reference

A site is one TOML file: `python deploy/run_site.py SITE.toml`, `python -m robot
--scenario SITE.toml`, `python bench/victims.py --scenario SITE.toml`. The embedded
default is `common/data/default_site.toml`; `bench/scenarios/` has more. Every
field below is checked when the file is loaded, and a wrong one is refused with
its path (`anchors.0.lat_deg`), the value and the reason. Unknown keys are errors
(a misspelt key is not silently ignored). Units are SI: metres, seconds, hertz,
degrees where the name says `_deg`. Site coordinates are ENU metres (east, north,
up) from `[origin]`.

This page is generated from the models in `common/edge/scenario.py` and
`common/propagation/scene.py` by `python -m common.edge.scenario_reference`; a
test fails when it is out of date.
"""


def _type_name(tp) -> str:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin is typing.Literal:
        return " or ".join(f'`"{a}"`' for a in args)
    if origin in (typing.Union, getattr(__import__("types"), "UnionType", None)):
        return " or ".join(_type_name(a) for a in args if a is not type(None)) + (
            ", optional" if type(None) in args else "")
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return f"list of {_type_name(args[0])}"
        return "[" + ", ".join(_type_name(a) for a in args) + "]"
    if origin is dict:
        return f"table of {_type_name(args[1])}"
    if isinstance(tp, type) and issubclass(tp, BaseModel):
        return f"table `{tp.__name__}`"
    return {float: "number", int: "integer", str: "string", bool: "true/false"}.get(tp, getattr(tp, "__name__", str(tp)))


def _range(field) -> str:
    parts = []
    for m in field.metadata:
        for name, sym in (("ge", ">="), ("gt", ">"), ("le", "<="), ("lt", "<")):
            v = getattr(m, name, None)
            if v is not None:
                parts.append(f"{sym} {v:g}" if isinstance(v, float) else f"{sym} {v}")
        if isinstance(m, at.MinLen):
            parts.append(f"at least {m.min_length}")
    return ", ".join(parts)


def _default(field) -> str:
    if field.is_required():
        return "required"
    v = field.default_factory() if field.default is PydanticUndefined else field.default
    if isinstance(v, BaseModel):
        return "its defaults"
    if v == () or v == {}:
        return "none"
    if isinstance(v, float):
        return f"`{v:g}`"
    if isinstance(v, dict):
        return ", ".join(f"{k} {x:g}" for k, x in v.items())
    if isinstance(v, tuple):
        return "`[" + ", ".join(f"{x:g}" if isinstance(x, float) else str(x) for x in v) + "]`"
    return f"`{str(v).lower() if isinstance(v, bool) else v}`"


def _models(root: type[BaseModel]) -> list[tuple[str, type[BaseModel]]]:
    """Every model reachable from ``root`` with its TOML table name, parents first."""
    out, seen = [], set()

    def walk(model, path, table):
        if model in seen:
            return
        seen.add(model)
        out.append((table, model))
        for fname, f in model.model_fields.items():
            tp = f.annotation
            for cand in (tp, *typing.get_args(tp)):
                if isinstance(cand, type) and issubclass(cand, BaseModel):
                    sub = f"{path}.{fname}" if path else fname
                    walk(cand, sub, f"[[{sub}]]" if typing.get_origin(tp) is tuple else f"[{sub}]")
    walk(root, "", "")
    return out


def reference_markdown() -> str:
    lines = [HEADER]
    for table, model in _models(Scenario):
        lines.append(f"## {table}" if table else "## Top level")
        doc = (model.__doc__ or "").strip().splitlines()[0] if model.__doc__ else ""
        if doc:
            lines += ["", doc]
        lines += ["", "| field | type | range | default | meaning |", "|---|---|---|---|---|"]
        for fname, f in model.model_fields.items():
            lines.append(f"| `{fname}` | {_type_name(f.annotation)} | {_range(f)} | {_default(f)} | "
                         f"{(f.description or '').replace('|', '/')} |")
        lines.append("")
    return "\n".join(lines).rstrip() + "\n"


def main() -> int:
    sys.stdout.write(reference_markdown())
    return 0


if __name__ == "__main__":
    sys.exit(main())
