"""python-can without its optional asammdf import: imported first by `rac` (bench.cli.main)
and by the sweep's workers.

``import can`` imports asammdf whenever it is installed (can.io.mf4, for python-can's MF4
logger, which the bench does not use): with the [mf4] extra that is ~1 s more on every `rac`
process's start (0.1-0.2 s without it here, `python -X importtime -c "import can"`). So python-can
is imported here with asammdf held back; bench.mf4log imports asammdf itself when a log.mf4 is
written or read.
"""

from __future__ import annotations

import sys
from typing import Any


class _HoldBack:
    """A meta-path finder that refuses asammdf (python-can takes the ImportError as 'absent')."""

    @staticmethod
    def find_spec(name: str, path: Any = None, target: Any = None) -> None:
        if name == "asammdf" or name.startswith("asammdf."):
            raise ImportError("asammdf is imported by bench.mf4log when it is needed")


if "can" not in sys.modules:
    _finder = _HoldBack()
    sys.meta_path.insert(0, _finder)
    try:
        import can  # noqa: F401
    finally:
        sys.meta_path.remove(_finder)
