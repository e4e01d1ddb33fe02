"""Writing benchmark results: one JSON object per file in benchmarks/results/ (device, versions, command, date,
runs), replaced atomically so that a run cut short never leaves half a file."""

from __future__ import annotations

import json
import os
from typing import Any


def write_json(path: str, doc: dict[str, Any]) -> None:
    """Write `doc` to `path` (folders made as needed) through a temporary file and a rename."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        json.dump(doc, f, indent=1)
    os.replace(tmp, path)
    print(f"wrote {path}", flush=True)
