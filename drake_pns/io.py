"""Atomic file writes and checked JSON reads, shared by configs, calibrations, sensitivity and
threshold files and checkpoints (plain Python: no torch, no pydrake)."""

import json
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path


@contextmanager
def atomic_open(path, mode="w"):
    """Open a temp file beside `path`; on success fsync it and os.replace it onto `path`, so a
    reader never sees a torn file and an interrupted writer leaves the old file intact."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, mode) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_json_atomic(path, obj):
    with atomic_open(path) as f:
        json.dump(obj, f, indent=2)
        f.write("\n")


def read_schema_json(path, schema, version):
    """Read a JSON file written with {"schema": schema, "schema_version": version, ...}."""
    d = json.loads(Path(path).read_text())
    if d.get("schema") != schema or d.get("schema_version") != version:
        raise ValueError(
            f"{path}: not a {schema} file of version {version} "
            f"(schema {d.get('schema')!r}, version {d.get('schema_version')!r})"
        )
    return d


def check_names(path, found, expected, what):
    """Raise ValueError naming `path` when the stored property names differ from `expected`."""
    if expected is not None and tuple(found) != tuple(expected):
        raise ValueError(f"{path}: {what} file is for properties {list(found)}, expected {list(expected)}")
