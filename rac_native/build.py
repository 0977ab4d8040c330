"""Build the native modules: ``python -m rac_native.build`` (what ``make native`` runs).

Compiles ``rac_native.MODULES`` with mypyc (needs mypy, from the ``native`` extra, and a C
compiler) into ``build/native/``, then writes the manifest of the sources' hashes that
``rac_native.check`` compares. The sources are not touched; nothing is built in place.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
from pathlib import Path

from rac_native import BUILD_DIR, GROUP, MANIFEST, MODULES, ROOT, source_hashes, source_path


def build(out: Path = BUILD_DIR) -> Path:
    """Compile MODULES into ``out``; return the manifest's path."""
    try:
        from mypyc.build import mypycify
        from setuptools import setup
    except ImportError as exc:
        raise SystemExit(f"rac_native.build: {exc}; pip install -e '.[native]'") from exc
    hashes = source_hashes()  # before compiling: a file edited meanwhile shows as stale
    if out.exists():
        shutil.rmtree(out)
    work = ROOT / "build" / "native-work"
    cwd = os.getcwd()
    os.chdir(ROOT)  # mypyc names modules by their paths relative to the working directory
    try:
        paths = [str(source_path(m).relative_to(ROOT)) for m in MODULES]
        setup(
            name="rac-native",
            # errors are reported for the compiled modules only, not for what they import
            ext_modules=mypycify(["--follow-imports=silent", *paths], opt_level="3",
                                 group_name=GROUP, target_dir=str(work / "c")),
            script_args=["-q", "build_ext", "--build-lib", str(out),
                         "--build-temp", str(work / "obj")],
        )
    finally:
        os.chdir(cwd)
    manifest = out / MANIFEST
    manifest.write_text(json.dumps({
        "cache_tag": sys.implementation.cache_tag, "modules": hashes,
    }, indent=1) + "\n")
    return manifest


def main() -> None:
    path = build()
    print(f"native build: {len(MODULES)} modules in {path.parent}")


if __name__ == "__main__":
    main()
