"""Scene registry (spec 8.2.1: metadata/scene_registry.json): seeds, families, hashes and
generation parameters, enough to replay every map. Written atomically."""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path

REGISTRY_VERSION = 1


def read_registry(path: str | Path) -> dict:
    p = Path(path)
    if not p.exists():
        return {"version": REGISTRY_VERSION, "scenes": {}}
    try:
        data = json.loads(p.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise ValueError(f"scene registry {str(p)!r} is not valid JSON ({e}); move it away or pick another --out") from None
    if not isinstance(data, dict) or not isinstance(data.get("scenes"), dict):
        raise ValueError(f"scene registry {str(p)!r}: expected an object with a 'scenes' mapping")
    return data


def write_json_atomic(path: str | Path, data) -> None:
    p = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=p.name + ".", suffix=".tmp", dir=p.parent)
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(data, f, indent=1, sort_keys=True)
            f.write("\n")
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, p)
    except BaseException:
        try:
            os.unlink(tmp)
        except OSError:
            pass
        raise


def add_entries(path: str | Path, entries: list[dict]) -> dict:
    """Merge ``entries`` (keyed by scene_id) into the registry at ``path``."""
    reg = read_registry(path)
    for e in entries:
        old = reg["scenes"].get(e["scene_id"])
        if old is not None and old.get("scene_hash") != e["scene_hash"]:
            # Same (family, seed) with another hash: other generator version or config.
            e = dict(e, replaces_hash=old.get("scene_hash"))
        reg["scenes"][e["scene_id"]] = e
    write_json_atomic(path, reg)
    return reg
