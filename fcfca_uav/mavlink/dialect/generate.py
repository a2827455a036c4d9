"""Regenerate ``fcfca.py`` from ``fcfca.xml`` with pymavlink's mavgen.

``python -m fcfca_uav.mavlink.dialect.generate``. mavgen resolves ``<include>``
relative to the XML file, so the generator copies pymavlink's own dialect XMLs
next to ours in a temporary directory; the generated module is committed.
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent


def main() -> None:
    import pymavlink
    from pymavlink.generator import mavgen

    src = Path(pymavlink.__file__).resolve().parent / "dialects" / "v20"
    with tempfile.TemporaryDirectory() as tmp:
        t = Path(tmp)
        for xml in src.glob("*.xml"):
            shutil.copy(xml, t / xml.name)
        shutil.copy(HERE / "fcfca.xml", t / "fcfca.xml")
        opts = mavgen.Opts(str(t / "fcfca"), wire_protocol="2.0", language="Python3",
                           validate=True, strict_units=False)
        mavgen.mavgen(opts, [str(t / "fcfca.xml")])
        shutil.copy(t / "fcfca.py", HERE / "fcfca.py")
    print(f"wrote {HERE / 'fcfca.py'}")


if __name__ == "__main__":
    main()
