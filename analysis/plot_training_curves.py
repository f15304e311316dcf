"""Figure: training curves of one or more runs against environment steps.

- task policy: training-episode success rate over the logged window (log.jsonl,
  ``success_rate_window``) and held-out success of the deterministic policy (eval.jsonl; the
  warm start's (the expert clone or init_checkpoint), from training_report.json, as a star at 0 PPO steps);
- exploration: rate of episodes whose estimate is accurate at the end (within the sensitivity
  thresholds, ``accurate_at_end_rate``) and failure rate (exploration/log.jsonl);
- exploration: per-property RMSE of the estimator, normalised units (``rmse_normalised``),
  with the task-informed thresholds of the run's sensitivity.json dashed (the properties that
  gate the switch);
- exploration: the estimator ensemble's loss (``estimator_nll``, mean Gaussian NLL per member
  over each PPO rollout).

Panels without data are left out. Reads ``<run>/task_policy/{log,eval}.jsonl``,
``<run>/exploration/log.jsonl`` and ``<run>/sensitivity/sensitivity.json``; a stage folder
itself (one holding log.jsonl) also works, and so does a shipped bundle
(``models/checkpoints/<task>``: ``logs/<stage>/...`` and its sensitivity.json, for bundles
trained since the pipeline copies the logs there).

    python analysis/plot_training_curves.py runs/striking --out training_curves.png
    python analysis/plot_training_curves.py runs/striking runs/edge_pushing --smooth 20
"""

import argparse
import json
import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import numpy as np  # noqa: E402
from _artefacts import read_jsonl, series  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402


def load_run(path):
    """{"task": log, "eval": log, "exploration": log} of a run folder (or of one stage folder)."""
    path = Path(path)
    if (path / "log.jsonl").is_file():  # a stage folder
        log = read_jsonl(path / "log.jsonl")
        is_exploration = any("accurate_at_end_rate" in e for e in log)
        return {
            "task": [] if is_exploration else log,
            "eval": read_jsonl(path / "eval.jsonl"),
            "exploration": log if is_exploration else [],
        }
    logs = path / "logs" if (path / "bundle.json").is_file() else path  # a shipped bundle
    sensitivity = path / ("sensitivity.json" if logs != path else "sensitivity/sensitivity.json")
    return {
        "task": read_jsonl(logs / "task_policy" / "log.jsonl"),
        "eval": read_jsonl(logs / "task_policy" / "eval.jsonl"),
        "exploration": read_jsonl(logs / "exploration" / "log.jsonl"),
        "warm_start": _warm_start_success(path / "training_report.json"),
        "thresholds": _thresholds(sensitivity),
    }


def _thresholds(path):
    """{property: task-informed threshold [normalised units]} of a sensitivity.json (the
    unsaturated properties), {} without the file."""
    if not path.is_file():
        return {}
    from drake_pns.sensitivity import load_sensitivity

    return {ps.name: ps.threshold for ps in load_sensitivity(path).properties if not ps.saturated}


def _warm_start_success(report_path):
    """The warm start's (expert clone or init_checkpoint) held-out success (training_report.json), or None."""
    if not report_path.is_file():
        return None
    stage = json.loads(report_path.read_text()).get("stages", {}).get("task_policy", {})
    return (stage.get("warm_start") or {}).get("held_out_success_rate")


def smooth(values, window):
    """Trailing moving average over `window` updates (the first points average fewer)."""
    v = np.asarray(values, dtype=float)
    if window <= 1 or v.size == 0:
        return v
    c = np.cumsum(np.insert(v, 0, 0.0))
    n = np.minimum(np.arange(1, v.size + 1), window)
    return (c[1:] - c[np.arange(1, v.size + 1) - n]) / n


def plot_training_curves(runs, out, window=10):
    """runs: {label: load_run(...)}; writes `out` and returns it."""
    panels = []
    if any(r["task"] or r["eval"] for r in runs.values()):
        panels.append("task")
    if any(r["exploration"] for r in runs.values()):
        panels += ["exploration", "rmse"]
    if any("estimator_nll" in e for r in runs.values() for e in r["exploration"]):
        panels.append("nll")
    if not panels:
        raise ValueError("no training log in any run")
    fig = Figure(figsize=(5.0 * len(panels), 3.6))
    axes = dict(zip(panels, fig.subplots(1, len(panels), squeeze=False)[0]))
    colours = matplotlib.colormaps["tab10"]
    multi = len(runs) > 1
    for i, (label, run) in enumerate(runs.items()):
        c, tag = colours(i % 10), (f"{label}: " if multi else "")
        if "task" in axes:
            ax = axes["task"]
            x, y = series(run["task"], "success_rate_window")
            if x:
                ax.plot(x, smooth(y, window), color=c, alpha=0.8, label=f"{tag}training window")
            x, y = series(run["eval"], "success_rate")
            if x:
                ax.plot(x, y, "o--", ms=4, color=c, label=f"{tag}held-out eval")
            if run.get("warm_start") is not None:  # plotted at 0 PPO steps
                ax.plot([0], [run["warm_start"]], "*", ms=10, color=c, label=f"{tag}held-out, warm start")
        if "exploration" in axes and run["exploration"]:
            ax = axes["exploration"]
            for key, ls, what in (
                ("accurate_at_end_rate", "-", "accurate at end"),
                ("failure_rate", ":", "failure"),
            ):
                x, y = series(run["exploration"], key)
                if x:
                    ax.plot(x, smooth(y, window), ls, color=c, label=f"{tag}{what}")
            ax = axes["rmse"]
            names = sorted({n for e in run["exploration"] for n in e.get("rmse_normalised", {})})
            styles = ("-", "--", ":", "-.")
            for j, name in enumerate(names):
                x, y = series(run["exploration"], f"rmse_normalised.{name}")
                pc, ls = (c, styles[j % 4]) if multi else (colours(j % 10), "-")
                ax.plot(x, smooth(y, window), ls, color=pc, label=f"{tag}{name}")
                if name in run.get("thresholds", {}):
                    ax.axhline(run["thresholds"][name], ls=(0, (4, 3)), lw=1, color=pc, alpha=0.8)
            if "nll" in axes:
                x, y = series(run["exploration"], "estimator_nll")
                if x:
                    axes["nll"].plot(x, smooth(y, window), color=c, label=f"{tag}estimator NLL")
    titles = {
        "task": ("task policy", "success rate"),
        "exploration": ("exploration episodes", "rate"),
        "rmse": ("estimator RMSE (dashed: task-informed thresholds)", "RMSE [normalised units]"),
        "nll": ("estimator loss", "Gaussian NLL per member"),
    }
    for key, ax in axes.items():
        ax.set_title(titles[key][0])
        ax.set_xlabel("environment steps")
        ax.set_ylabel(titles[key][1])
        if key not in ("rmse", "nll"):
            ax.set_ylim(-0.03, 1.03)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    fig.suptitle(f"training curves (window curves: moving average over {window} updates)", fontsize=9)
    fig.tight_layout()
    fig.savefig(out, dpi=120)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+", help="run folders (runs/<task>) or stage folders")
    ap.add_argument("--labels", nargs="*", help="legend label per run (default: folder names)")
    ap.add_argument("--smooth", type=int, default=10, help="moving-average window over updates (1 = raw)")
    ap.add_argument("--out", default="training_curves.png", help="PNG to write")
    args = ap.parse_args(argv)
    labels = args.labels or [Path(r).resolve().name for r in args.runs]
    if len(labels) != len(args.runs):
        ap.error("give one --labels entry per run")
    try:
        plot_training_curves({lab: load_run(r) for lab, r in zip(labels, args.runs)}, args.out, args.smooth)
    except ValueError as err:
        print(f"plot_training_curves: error: {err} ({', '.join(args.runs)})", file=sys.stderr)
        return 2
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
