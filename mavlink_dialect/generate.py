"""Generate the Python module of the formation dialect with pymavlink's mavgen.

The module in ``mavlink_dialect/generated/formation.py`` is never edited by
hand: run ``python -m mavlink_dialect.generate`` (``make dialect``) after
changing ``formation.xml``. Generation is offline: mavgen resolves
``<include>common.xml</include>`` relative to the XML file, so the XML is
copied into a temporary folder next to the common.xml, standard.xml and
minimal.xml that ship inside pymavlink.

``python -m mavlink_dialect.generate --check`` exits 1 when the committed
module differs from what the XML generates (the suite runs the same check).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import shutil
import sys
import tempfile
from pathlib import Path

from pymavlink.dialects import v20
from pymavlink.generator import mavgen

PACKAGE_DIR = Path(__file__).resolve().parent
DIALECT_XML = PACKAGE_DIR / "formation.xml"
GENERATED_MODULE = PACKAGE_DIR / "generated" / "formation.py"
INCLUDED_XML = ("common.xml", "standard.xml", "minimal.xml")


def pymavlink_dialect_dir() -> Path:
    """Folder of the MAVLink 2 XML definitions shipped inside pymavlink."""
    return Path(v20.__file__).resolve().parent


def generate_source(xml_path: Path = DIALECT_XML) -> str:
    """Run mavgen on ``xml_path`` and return the generated module's text."""
    with tempfile.TemporaryDirectory(prefix="formation-mavgen-") as tmp:
        work = Path(tmp)
        shutil.copy(xml_path, work / "formation.xml")
        for name in INCLUDED_XML:
            shutil.copy(pymavlink_dialect_dir() / name, work / name)
        out = work / "out"
        out.mkdir()
        opts = mavgen.Opts(
            str(out / "formation"),
            wire_protocol="2.0",
            language="Python3",
            validate=True,
            strict_units=True,
        )
        # mavgen prints its progress and the warnings of common.xml itself;
        # only a failure matters here.
        chatter = io.StringIO()
        with contextlib.redirect_stdout(chatter):
            ok = mavgen.mavgen(opts, [str(work / "formation.xml")])
        if not ok:
            raise RuntimeError(f"mavgen failed on {xml_path}:\n{chatter.getvalue()}")
        return (out / "formation.py").read_text(encoding="utf-8")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--check",
        action="store_true",
        help="exit 1 if the committed module differs from the XML's output",
    )
    args = parser.parse_args(argv)
    source = generate_source()
    if args.check:
        current = GENERATED_MODULE.read_text(encoding="utf-8")
        if current != source:
            print(f"{GENERATED_MODULE} is stale: run `make dialect`", file=sys.stderr)
            return 1
        print(f"{GENERATED_MODULE} matches {DIALECT_XML.name}")
        return 0
    GENERATED_MODULE.write_text(source, encoding="utf-8")
    print(f"wrote {GENERATED_MODULE}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
