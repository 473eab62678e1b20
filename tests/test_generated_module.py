"""The module in use is exactly what mavgen makes of formation.xml."""

from __future__ import annotations

import xml.etree.ElementTree as ET

from mavlink_dialect.generate import DIALECT_XML, GENERATED_MODULE, generate_source
from mavlink_dialect.generated import formation as mavlink


def test_committed_module_matches_the_xml() -> None:
    assert GENERATED_MODULE.read_text(encoding="utf-8") == generate_source(), (
        "mavlink_dialect/generated/formation.py is stale: run `make dialect`"
    )


def test_imported_module_is_the_committed_file() -> None:
    assert mavlink.__file__ is not None
    assert GENERATED_MODULE.samefile(mavlink.__file__)


def test_every_xml_message_and_field_is_in_the_module() -> None:
    for msg in ET.parse(DIALECT_XML).getroot().findall("./messages/message"):
        cls = mavlink.mavlink_map[int(msg.attrib["id"])]
        assert cls.msgname == msg.attrib["name"]
        assert cls.fieldnames == [f.attrib["name"] for f in msg.findall("field")]
