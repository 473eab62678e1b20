"""The dialect XML: ids, includes, units."""

from __future__ import annotations

import re
import xml.etree.ElementTree as ET

import pytest

from mavlink_dialect.generate import DIALECT_XML, pymavlink_dialect_dir

ROOT = ET.parse(DIALECT_XML).getroot()
MESSAGES = ROOT.findall("./messages/message")
UNIT_IN_NAME = re.compile(r"_(m|m_s|m_s2|m2|m2_s2|rad|rad_s|us|ms|s)$")


def shipped_dialect_ids() -> dict[int, str]:
    """Every message id used by any dialect XML that pymavlink ships."""
    ids: dict[int, str] = {}
    base = pymavlink_dialect_dir().parent
    for xml in sorted(base.glob("v*/*.xml")):
        for msg in ET.parse(xml).getroot().iter("message"):
            ids[int(msg.attrib["id"])] = f"{xml.parent.name}/{xml.name}:{msg.attrib['name']}"
    return ids


def test_includes_common() -> None:
    assert [inc.text for inc in ROOT.findall("include")] == ["common.xml"]


def test_defines_the_two_formation_messages() -> None:
    names = {m.attrib["name"] for m in MESSAGES}
    assert {"CAMERA_RELATIVE_BEARING", "FORMATION_STATUS"} <= names


@pytest.mark.parametrize("msg", MESSAGES, ids=lambda m: m.attrib["name"])
def test_ids_are_mavlink2_only_and_clash_with_no_shipped_dialect(msg: ET.Element) -> None:
    msg_id = int(msg.attrib["id"])
    assert 255 < msg_id < 2**24
    shipped = shipped_dialect_ids()
    assert len(shipped) > 300, "expected pymavlink's dialects to be found"
    assert msg_id not in shipped, f"id {msg_id} is already {shipped.get(msg_id)}"


SUFFIX_UNITS = {"m": "m", "m_s": "m/s", "m_s2": "m/s/s", "m2": "m^2", "rad": "rad", "us": "us"}
UNITLESS = {
    "frame_id",
    "observer_sysid",
    "detected_sysid",
    "flags",
    "reference_sysid",
    "state",
    "nis",
    "measurements_rejected",
}


@pytest.mark.parametrize(
    "field",
    [f for m in MESSAGES for f in m.findall("field")],
    ids=lambda f: f.attrib["name"],
)
def test_every_physical_field_states_its_unit(field: ET.Element) -> None:
    name = field.attrib["name"]
    assert (field.text or "").strip(), f"{name} has no description"
    if name in UNITLESS:
        return
    suffix = UNIT_IN_NAME.search(name)
    units = field.attrib.get("units")
    assert units or suffix, f"{name} has no unit in its name or units attribute"
    if units and suffix:
        assert SUFFIX_UNITS[suffix.group(1)] == units, f"{name} says {units}"
    if not units:
        assert suffix and "m^2/s^2" in (field.text or ""), name
