"""What the uncertainty thresholds' percentile q does to a shipped bundle's switch.

The pipeline's stage 4 takes the q-th percentile of the uncertainty at a forced switch over
the successful episodes (drake_pns.uncertainty; the paper names a percentile without its value,
ours is 90). This script reruns that stage's forced-switch episodes on a bundle (same episode
count, switch-step draws and seed as the pipeline's ThresholdConfig), computes the thresholds
for each q, and evaluates each as a one-shot run on an independent seed (never the headline
evaluation's 424242 unless asked): success, exploration success, exploration time and what
decided the switch. Nothing is written into the bundle.

    python analysis/threshold_percentile.py --task striking --q 90,85,80,75,70 --episodes 300 --seed 31337
"""

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

KEYS = (
    "success_rate",
    "success_rate_ci95",
    "exploration_success_rate",
    "exploration_time_s_mean",
    "switch_decided_by",
)


def forced_switch_data(bundle, cfg, workers, episodes=None):
    """(uncertainties (E, P) at the forced switch, success (E,)) of the pipeline's stage-4
    episodes for this bundle (pipeline.forced_switch_episodes; `episodes` fewer of them)."""
    from drake_pns.training.pipeline import forced_switch_episodes

    if episodes:
        cfg = replace(cfg, thresholds=replace(cfg.thresholds, episodes=episodes))
    _, records = forced_switch_episodes(cfg, bundle, workers)
    return np.array([r.uncertainty_normalised for r in records]), np.array([r.success for r in records])


def sweep(folder, task, qs, *, episodes, seed, workers=0, forced_episodes=None, log=print):
    """{q: summary} for each percentile q [%] in qs, plus "shipped" (the bundle's thresholds)."""
    from drake_pns.bundle import load_bundle
    from drake_pns.evaluation import evaluate_one_shot
    from drake_pns.properties import property_set
    from drake_pns.sensitivity import load_sensitivity
    from drake_pns.training.pipeline import PipelineConfig
    from drake_pns.uncertainty import compute_thresholds

    bundle = load_bundle(folder, task)
    cfg = PipelineConfig.for_task(task).resolved()
    names = property_set(task).names
    start = time.perf_counter()
    unc, ok = forced_switch_data(bundle, cfg, workers, forced_episodes)
    log(f"forced-switch episodes: {len(ok)} ({int(ok.sum())} succeeded), {time.perf_counter() - start:.0f} s")
    sens = load_sensitivity(Path(folder) / "sensitivity.json", names=names)
    relevant = np.array([not ps.saturated for ps in sens.properties])
    horizon = cfg.task_policy.vec.env.horizon_steps
    out = {}
    for q in qs:
        th = np.asarray(
            compute_thresholds(names, unc, ok, bundle.estimator_id, q=q, relevant=relevant).thresholds
        )
        summary, _ = evaluate_one_shot(
            replace(bundle, uncertainty_thresholds=th),
            episodes=episodes,
            seed=seed,
            workers=workers,
            task_horizon_steps=horizon,
        )
        row = {k: summary[k] for k in KEYS}
        row["thresholds"] = {n: float(v) for n, v in zip(names, th) if np.isfinite(v)}
        out[str(q)] = row
        log(f"q = {q:g}: {json.dumps(row)}")
    return {
        "task": task,
        "bundle": str(folder),
        "shipped_thresholds": {
            n: float(v) for n, v in zip(names, bundle.uncertainty_thresholds) if np.isfinite(v)
        },
        "episodes": episodes,
        "seed": seed,
        "forced_switch_episodes": int(len(ok)),
        "by_q": out,
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--task", default="striking")
    ap.add_argument("--checkpoints", help="bundle folder (default models/checkpoints/<task>)")
    ap.add_argument("--q", default="90,85,80,75,70", help="comma-separated percentiles [%%]")
    ap.add_argument("--episodes", type=int, default=300, help="one-shot episodes per q")
    ap.add_argument("--seed", type=int, default=31337, help="evaluation seed (independent of 424242)")
    ap.add_argument(
        "--forced-episodes", type=int, default=0, help="0 = the pipeline's ThresholdConfig.episodes"
    )
    ap.add_argument("--workers", type=int, default=0)
    ap.add_argument("--json", action="store_true", help="print the result as one JSON line at the end")
    args = ap.parse_args(argv)
    try:
        qs = [float(x) for x in args.q.split(",")]
    except ValueError:
        ap.error(f"--q: not a comma-separated list of numbers: {args.q!r}")
    if any(not 0.0 < q <= 100.0 for q in qs):
        ap.error(f"--q: percentiles lie in (0, 100], got {args.q}")
    folder = Path(
        args.checkpoints or Path(__file__).resolve().parent.parent / "models" / "checkpoints" / args.task
    )
    if not (folder / "bundle.json").is_file():
        print(f"threshold_percentile: error: no bundle at {folder}", file=sys.stderr)
        return 2
    result = sweep(
        folder,
        args.task,
        qs,
        episodes=args.episodes,
        seed=args.seed,
        workers=args.workers,
        forced_episodes=args.forced_episodes or None,
    )
    if args.json:
        print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
