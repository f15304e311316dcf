"""Readers shared by the analysis scripts: the artefacts the pipeline writes, as plain Python.

- ``read_jsonl``: a stage log (``<run>/task_policy/log.jsonl``, ``eval.jsonl``,
  ``<run>/exploration/log.jsonl``), one dict per line; a missing file reads as [].
- ``load_records``: episode records (``drake_pns.evaluation.EpisodeRecord`` as dicts) from a
  ``pns evaluate --records`` file ({"summary", "episodes"}) or an uncertainty-threshold stage's
  ``uncertainty_data.json`` ({"property_names", "switch_steps", "records"}).

numpy and the plain drake_pns modules only (no torch, no pydrake).
"""

import json
from pathlib import Path

from drake_pns.properties import PROPERTY_SETS, property_set


def read_jsonl(path):
    path = Path(path)
    if not path.is_file():
        return []
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def series(entries, key):
    """(env_steps, values) of the entries that hold `key` (a dotted key reads nested dicts)."""
    xs, ys = [], []
    for e in entries:
        v = e
        for part in key.split("."):
            v = v.get(part) if isinstance(v, dict) else None
        if v is not None and "env_steps" in e:
            xs.append(e["env_steps"])
            ys.append(float(v))
    return xs, ys


def task_of(names):
    """The task whose property set has exactly these names (in order), or None."""
    for task, pset in PROPERTY_SETS.items():
        if tuple(pset.names) == tuple(names):
            return task
    return None


def load_records(path, task=None):
    """-> (task, property_names, records) from either records file format (module doc)."""
    d = json.loads(Path(path).read_text())
    if "records" in d:
        records, names = d["records"], d.get("property_names")
    elif "episodes" in d:
        records, names = d["episodes"], None
        task = task or d.get("summary", {}).get("task")
    else:
        raise ValueError(
            f"{path}: neither an uncertainty_data.json ('records') nor a records file ('episodes')"
        )
    if names is None:
        if task is None:
            raise ValueError(f"{path}: the records name no task; pass --task")
        names = property_set(task).names
    task = task or task_of(names)
    if task is None:
        raise ValueError(f"{path}: property names {names} match no task; pass --task")
    return task, list(names), records
