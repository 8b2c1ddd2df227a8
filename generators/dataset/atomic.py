"""Files replaced all or nothing: a reader sees the old file or the new one, never a part."""
from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from generators.dataset.space import no_space_error


def write_json_atomic(path: Path, obj: Any) -> None:
    """Replace `path` with `obj` as JSON, all or nothing (a failed write leaves the old file and no .tmp)."""
    tmp = path.with_name(path.name + ".tmp")
    try:
        with open(tmp, "w") as f:
            json.dump(obj, f, indent=1)
            f.flush()
            os.fsync(f.fileno())
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        raise no_space_error(path, exc) or exc
    os.replace(tmp, path)
