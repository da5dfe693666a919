"""The README's key table says what mavwire.schema defines: the same keys, every field named."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

from mavwire import schema
from mission.intake import VALIDATORS

README = Path(__file__).resolve().parents[2] / "README.md"


def readme_rows() -> dict[str, str]:
    """Key pattern -> the rest of its row, from the README's "Telemetry (Zenoh)" table."""
    text = README.read_text(encoding="utf-8")
    section = text[text.index("## Telemetry (Zenoh)"):]
    section = section[:section.index("\n## ", 1)]
    rows = {}
    for line in section.splitlines():
        m = re.match(r"\| `(uav/<sysid>/[^`]+)` \|(.*)\|$", line)
        if m:
            rows[m.group(1)] = m.group(2)
    return rows


def field_names(sch: dict[str, Any]) -> set[str]:
    """Every property name of a JSON Schema, nested objects and their items included."""
    names: set[str] = set()
    for key in ("properties",):
        for name, sub in sch.get(key, {}).items():
            names.add(name)
            names |= field_names(sub)
    if isinstance(sch.get("items"), dict):
        names |= field_names(sch["items"])
    return names


def test_the_readme_lists_the_keys_of_the_schema_in_order():
    assert list(readme_rows()) == [k.pattern for k in schema.KEYS]


def test_the_readme_names_every_field_of_every_schema():
    rows = readme_rows()
    missing = {k.pattern: sorted(n for n in field_names(k.schema)
                                 if not re.search(rf"\b{re.escape(n)}\b", rows[k.pattern]))
               for k in schema.KEYS if k.schema is not None}
    assert {k: v for k, v in missing.items() if v} == {}


def test_the_field_check_sees_a_missing_name():
    sch = {"properties": {"a": {"type": "object", "properties": {"deep_name": {}}}}}
    assert field_names(sch) == {"a", "deep_name"}


def test_every_documented_topic_has_a_schema_and_an_intake_check():
    assert set(VALIDATORS) == set(schema.TOPICS) == set(schema.TOPIC_SCHEMAS)
    assert all(schema.parse_key(f"uav/1/{t}") == (1, t) for t in schema.TOPICS)
