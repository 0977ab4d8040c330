"""`rac fmu export`: our plant as an FMI 2.0 co-simulation FMU (pythonfmu), units declared.

The FMU carries the slave script (``sim_bus/fmu_slave.py``), the packages it imports
(``sim_bus``, ``rac_core``, ``rac_native``, pure Python) and the config's plant parameters. Its
binary is pythonfmu's (shipped in pythonfmu's wheel, linux64 and win64): it runs the Python
inside the process that loads it, so an importer needs a Python 3 with numpy-free stdlib only
(the plant uses none) whose libpython is loaded (any Python host such as fmpy; other tools:
docs/interop.md).
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import tempfile
import zipfile
from pathlib import Path
from xml.etree import ElementTree

from bench.config import BenchConfig
from bench.errors import BenchError

EXTRA = "pip install -e '.[fmu]'"
PACKAGES = ("sim_bus", "rac_core", "rac_native")
SLAVE_MODULE = "rac_plant_slave"  # the script's name inside the FMU


class FmuExportError(BenchError):
    """The FMU could not be built (the message says why)."""


def export_fmu(cfg: BenchConfig, out: Path, kind: str = "full") -> Path:
    """Write ``out`` (an .fmu) holding the ``kind`` plant with ``cfg.plant``; return its path."""
    try:
        from pythonfmu import FmuBuilder
    except ImportError:
        raise FmuExportError(f"rac fmu export needs pythonfmu: {EXTRA}") from None
    import sim_bus.fmu_slave as slave

    if kind not in ("full", "control"):
        raise FmuExportError(f"--plant must be full or control, not {kind!r}")
    out = Path(out)
    if out.suffix != ".fmu":
        raise FmuExportError(f"{out}: an FMU's file name ends in .fmu")
    root = Path(slave.__file__).resolve().parents[1]
    with tempfile.TemporaryDirectory(prefix="rac-fmu-") as tmp:
        work = Path(tmp)
        script = work / f"{SLAVE_MODULE}.py"
        shutil.copy2(slave.__file__, script)
        spec = {"kind": kind, "params": dataclasses.asdict(cfg.plant), "config": cfg.source}
        (work / slave.PLANT_FILE).write_text(json.dumps(spec, indent=1))
        files = [work / slave.PLANT_FILE]
        for pkg in PACKAGES:
            dest = work / "pkgs" / pkg
            shutil.copytree(root / pkg, dest, ignore=shutil.ignore_patterns("__pycache__"))
            files.append(dest)
        out.parent.mkdir(parents=True, exist_ok=True)
        built = FmuBuilder.build_FMU(script, dest=out, project_files=files)
    declare_units(Path(built), slave.UNITS)
    return Path(built)


def declare_units(fmu: Path, units: dict[str, str]) -> None:
    """Add ``UnitDefinitions`` and each Real's ``unit`` to the FMU's modelDescription.xml, and
    the outputs as ``InitialUnknowns`` (calculated at initialisation; fmpy's validation asks for
    them): pythonfmu 0.7 writes neither."""
    with zipfile.ZipFile(fmu) as z:
        entries = {i.filename: z.read(i.filename) for i in z.infolist()}
    root = ElementTree.fromstring(entries["modelDescription.xml"])
    used = sorted(set(units.values()))
    defs = ElementTree.Element("UnitDefinitions")
    for u in used:
        ElementTree.SubElement(defs, "Unit", name=u)
    # the schema's order: after CoSimulation and before LogCategories
    children = list(root)
    at = next((i for i, c in enumerate(children) if c.tag != "CoSimulation"), len(children))
    root.insert(at, defs)
    for sv in root.iter("ScalarVariable"):
        real = sv.find("Real")
        if real is not None and sv.get("name") in units:
            real.set("unit", units[sv.get("name")])
    structure = root.find("ModelStructure")
    outputs = structure.find("Outputs") if structure is not None else None
    if outputs is not None and structure.find("InitialUnknowns") is None:
        initial = ElementTree.SubElement(structure, "InitialUnknowns")
        for unknown in outputs:
            ElementTree.SubElement(initial, "Unknown", index=unknown.get("index"))
    entries["modelDescription.xml"] = ElementTree.tostring(root, encoding="UTF-8",
                                                           xml_declaration=True)
    tmp = fmu.with_suffix(".fmu.tmp")
    with zipfile.ZipFile(tmp, "w", zipfile.ZIP_DEFLATED) as z:
        for name, data in entries.items():
            z.writestr(name, data)
    tmp.replace(fmu)


def validate(fmu: Path) -> list[str] | None:
    """fmpy's validation of the FMU: its problems ([] when it passes; None: no fmpy here)."""
    try:
        from fmpy.validation import validate_fmu
    except ImportError:
        return None
    return list(validate_fmu(str(fmu)))
