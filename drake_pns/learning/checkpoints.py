"""Checkpoints: atomic save and checked load of one module's weights, torch only.

A checkpoint is a plain dict, loadable with ``torch.load(weights_only=True)``::

    {"format_version": 1, "kind": "task_policy" | "exploration_policy" | "estimator",
     "task": "striking" | ..., "property_names": [...], "config": {plain, resolved config},
     "state_dict": {name: tensor}}

Saving writes a temporary file in the target folder and ``os.replace``s it, so a crash or a
full disk never leaves a half-written checkpoint under the final name. Loading checks the file,
its format and that it belongs to the expected kind, task and property set, and raises
``CheckpointError`` naming the file and the mismatch.
"""

from pathlib import Path

import torch

from drake_pns.io import atomic_open

FORMAT_VERSION = 1
KINDS = ("task_policy", "exploration_policy", "estimator")
_KEYS = ("format_version", "kind", "task", "property_names", "config", "state_dict")


class CheckpointError(RuntimeError):
    """A checkpoint that is missing, unreadable, or belongs to another kind/task/property set."""


def _check_plain(value, where):
    """Configs must be plain (dict/list/str/number/bool/None) so weights_only loading works."""
    if isinstance(value, dict):
        for k, v in value.items():
            if not isinstance(k, str):
                raise TypeError(f"checkpoint config key {k!r} at {where} is not a string")
            _check_plain(v, f"{where}.{k}")
    elif isinstance(value, (list, tuple)):
        for i, v in enumerate(value):
            _check_plain(v, f"{where}[{i}]")
    elif not (value is None or isinstance(value, (str, int, float, bool))):
        raise TypeError(f"checkpoint config value at {where} is a {type(value).__name__}, not a plain value")


def _to_cpu(value):
    """Tensors detached to the CPU, recursively through dicts and lists (optimizer states)."""
    if isinstance(value, torch.Tensor):
        return value.detach().cpu()
    if isinstance(value, dict):
        return {k: _to_cpu(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return type(value)(_to_cpu(v) for v in value)
    return value


def save_checkpoint(path, *, kind, task, property_names, config, state_dict):
    """Write the checkpoint dict atomically to `path`; returns the Path."""
    if kind not in KINDS:
        raise ValueError(f"unknown checkpoint kind {kind!r}; known: {', '.join(KINDS)}")
    _check_plain(config, "config")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    payload = {
        "format_version": FORMAT_VERSION,
        "kind": kind,
        "task": task,
        "property_names": list(property_names),
        "config": config,
        "state_dict": _to_cpu(state_dict),
    }
    with atomic_open(path, "wb") as f:
        torch.save(payload, f)
    return path


def load_checkpoint(path, expected_kind, task, property_names, map_location="cpu"):
    """Load and check a checkpoint; returns its dict. Raises CheckpointError on any mismatch."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path}: no such file")
    try:
        ckpt = torch.load(path, map_location=map_location, weights_only=True)
    except Exception as e:  # truncated zip, bad pickle, not a torch file at all
        raise CheckpointError(f"checkpoint {path}: unreadable or truncated ({type(e).__name__}: {e})") from e
    if not isinstance(ckpt, dict) or any(k not in ckpt for k in _KEYS):
        missing = [k for k in _KEYS if not isinstance(ckpt, dict) or k not in ckpt]
        raise CheckpointError(f"checkpoint {path}: not a drake_pns checkpoint (missing {missing})")
    if ckpt["format_version"] != FORMAT_VERSION:
        raise CheckpointError(
            f"checkpoint {path}: format version {ckpt['format_version']}, this code reads {FORMAT_VERSION}"
        )
    if ckpt["kind"] != expected_kind:
        raise CheckpointError(f"checkpoint {path}: holds a {ckpt['kind']!r}, expected a {expected_kind!r}")
    if ckpt["task"] != task:
        raise CheckpointError(f"checkpoint {path}: trained for task {ckpt['task']!r}, not {task!r}")
    if list(ckpt["property_names"]) != list(property_names):
        raise CheckpointError(
            f"checkpoint {path}: property set {list(ckpt['property_names'])} does not match "
            f"{list(property_names)}"
        )
    return ckpt
