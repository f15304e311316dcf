"""Per-stage training logs: one JSON line per update (log.jsonl) and the same scalars as
TensorBoard events (tb/ in the stage's folder; `tensorboard --logdir runs/`)."""

import json
import numbers
from pathlib import Path

from drake_pns.config import ConfigError
from drake_pns.io import atomic_open


def prepare_run_dir(run_dir, checkpoint_name, resume):
    """The stage folder as a Path, created; refuses a fresh start over a stage's checkpoint
    (its logs would mix two runs): resume it or choose another folder."""
    run_dir = Path(run_dir)
    if not resume and (run_dir / checkpoint_name).exists():
        raise ConfigError(
            f"{run_dir} already holds a checkpoint ({checkpoint_name}); pass resume=True "
            "(pns train --resume) to continue it, or choose another run folder"
        )
    run_dir.mkdir(parents=True, exist_ok=True)
    return run_dir


def _flatten(entry, prefix=""):
    for k, v in entry.items():
        if isinstance(v, dict):
            yield from _flatten(v, f"{prefix}{k}/")
        elif isinstance(v, numbers.Number) and not isinstance(v, bool):
            yield f"{prefix}{k}", float(v)


def truncate_after(path, update):
    """Drop the lines of a JSON-lines log whose "update" exceeds `update` (atomically: an
    interrupted rewrite leaves the old file), and a last line torn by a kill. Returns the largest "env_steps" of the lines
    kept (0 if none)."""
    lines = Path(path).read_text().splitlines()
    kept, last_step = [], 0
    for i, line in enumerate(lines):
        try:
            entry = json.loads(line)
        except json.JSONDecodeError:
            if i == len(lines) - 1:  # torn by the kill mid-write
                break
            raise
        if entry["update"] <= update:
            kept.append(line + "\n")
            last_step = max(last_step, entry["env_steps"])
    with atomic_open(path) as f:
        f.writelines(kept)
    return last_step


class StageLog:
    """The logs of one stage: JSON lines appended per `write(entry, step, name)` (every entry
    carries "update", the PPO updates done, and "env_steps", equal to `step`) and, with
    `tensorboard`, the entry's numbers as scalars at `step`.

    `resume_update`: the updates held by the checkpoint the stage continues from. Lines that
    a killed run wrote after that checkpoint are dropped from every *.jsonl log in the folder,
    and TensorBoard hides its events past the last kept step (SummaryWriter's purge_step), so
    a resumed stage logs each update once, as an uninterrupted run does. None: append as is."""

    def __init__(self, folder, tensorboard=True, resume_update=None):
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        purge_step = None
        if resume_update is not None:
            steps = [truncate_after(p, resume_update) for p in sorted(self.folder.glob("*.jsonl"))]
            if (self.folder / "tb").is_dir():
                purge_step = max(steps, default=0) + 1
        self._tb = None
        if tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            self._tb = SummaryWriter(str(self.folder / "tb"), purge_step=purge_step)

    def write(self, entry, step, name="log.jsonl"):
        with open(self.folder / name, "a") as f:
            f.write(json.dumps(entry) + "\n")
        if self._tb is not None:
            for key, value in _flatten(entry):
                self._tb.add_scalar(key if name == "log.jsonl" else f"{Path(name).stem}/{key}", value, step)

    def close(self):
        if self._tb is not None:
            self._tb.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def time_shares(state):
    """Where a stage's wall-clock went (training_report.json keys): rollout_s and update_s [s]
    (PPO's rollouts and its updates, estimator passes included where a stage has them) and
    update_share (update_s over the stage's wall_s: the learner's share, the throughput issue's
    "at most 30 %"); the rest is warm starts, evaluations and checkpoints."""
    return {
        "rollout_s": round(state.rollout_s, 3),
        "update_s": round(state.update_s, 3),
        "update_share": round(state.update_s / state.wall_s, 3) if state.wall_s > 0 else None,
    }
