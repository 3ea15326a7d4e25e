"""docs/scenario.md is the reference the scenario models generate (it cannot drift)."""

from pathlib import Path

from common.edge.scenario import Scenario
from common.edge.scenario_reference import reference_markdown

DOC = Path(__file__).resolve().parents[2] / "docs" / "scenario.md"


def test_the_site_file_reference_is_up_to_date():
    assert DOC.read_text() == reference_markdown(), \
        "docs/scenario.md is stale: python -m common.edge.scenario_reference > docs/scenario.md"


def test_every_field_of_every_table_is_described():
    text = reference_markdown()
    for name, field in Scenario.model_fields.items():
        assert f"| `{name}` |" in text and field.description
    for table in ("[origin]", "[room]", "[radio]", "[timing]", "[[anchors]]", "[[robots]]", "[[scene.slabs]]",
                  "[[scene.bodies]]"):
        assert f"## {table}" in text
    rows = [ln for ln in text.splitlines() if ln.startswith("| `")]
    assert rows and all(not ln.rstrip().endswith("|  |") for ln in rows), "a field has no description"
