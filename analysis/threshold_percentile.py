"""What the uncertainty thresholds' percentile q does to a shipped bundle's switch.

The pipeline's stage 4 takes the q-th percentile of the uncertainty at a forced switch over
the successful episodes (drake_pns.uncertainty; the paper names a percentile without its value,
ours is 90). This script reruns that stage's forced-switch episodes on a bundle (same episode
count, switch-step draws and seed as the pipeline's ThresholdConfig), computes the thresholds
for each q, and evaluates each as a one-shot run on an independent seed (never the headline
evaluation's 424242 unless asked): success, exploration success, exploration time and what
decided the switch. Nothing is written into the bundle.

`--min-switch-step K1,K2,...` also computes each q over only the successful episodes whose
switch was forced at control step K or later (the forced draws are kept, the earlier ones left
out): a switch forced before the poke has read nothing, yet some such pucks land on the prior
and their prior-sized uncertainty then sits in the successful set (docs/EXPERIMENTS.md, session
15). K = 0 is the pipeline's stage 4. `--data FILE` reads the forced-switch episodes from the
bundle's own run (`RUN/uncertainty_thresholds/uncertainty_data.json`, made with the same
estimator; the file does not record which) instead of simulating them again.

    python analysis/threshold_percentile.py --task striking --q 90,85,80,75,70 --episodes 300 --seed 31337
    python analysis/threshold_percentile.py --task striking --q 90 --min-switch-step 0,8,16,40 \
        --data RUN/uncertainty_thresholds/uncertainty_data.json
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
    """(uncertainties (E, P) at the forced switch, success (E,), switch steps (E,)) of the
    pipeline's stage-4 episodes for this bundle (pipeline.forced_switch_episodes; `episodes`
    fewer of them)."""
    from drake_pns.training.pipeline import forced_switch_episodes

    if episodes:
        cfg = replace(cfg, thresholds=replace(cfg.thresholds, episodes=episodes))
    steps, records = forced_switch_episodes(cfg, bundle, workers)
    return (
        np.array([r.uncertainty_normalised for r in records]),
        np.array([r.success for r in records]),
        np.asarray(steps),
    )


def read_forced_switch_data(path, names):
    """The same triple from a run's stage-4 file (uncertainty_data.json); its property names
    must be `names`."""
    data = json.loads(Path(path).read_text())
    if list(data["property_names"]) != list(names):
        raise ValueError(f"{path}: properties {data['property_names']}, the bundle's task has {list(names)}")
    records = data["records"]
    return (
        np.array([r["uncertainty_normalised"] for r in records]),
        np.array([bool(r["success"]) for r in records]),
        np.asarray(data["switch_steps"]),
    )


def sweep(
    folder,
    task,
    qs,
    *,
    episodes,
    seed,
    workers=0,
    forced_episodes=None,
    min_switch_steps=(0,),
    data=None,
    log=print,
):
    """{q: summary} for each percentile q [%] in qs (keyed "q" for min switch step 0, "q@K" for
    the thresholds over switches forced at step K or later), plus the bundle's shipped
    thresholds."""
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
    if data:
        unc, ok, steps = read_forced_switch_data(data, names)
    else:
        unc, ok, steps = forced_switch_data(bundle, cfg, workers, forced_episodes)
    log(f"forced-switch episodes: {len(ok)} ({int(ok.sum())} succeeded), {time.perf_counter() - start:.0f} s")
    sens = load_sensitivity(Path(folder) / "sensitivity.json", names=names)
    relevant = np.array([not ps.saturated for ps in sens.properties])
    horizon = cfg.task_policy.vec.env.horizon_steps
    out = {}
    for first, q in ((first, q) for first in min_switch_steps for q in qs):
        late = steps >= first
        if not (ok & late).any():
            raise ValueError(f"no successful forced switch at step {first} or later")
        th = np.asarray(
            compute_thresholds(
                names, unc[late], ok[late], bundle.estimator_id, q=q, relevant=relevant
            ).thresholds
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
        row["successful_forced_switches"] = int((ok & late).sum())
        key = str(q) if first == 0 else f"{q}@{first}"
        out[key] = row
        log(f"q = {q:g}, switches from step {first}: {json.dumps(row)}")
    return {
        "task": task,
        "bundle": str(folder),
        "shipped_thresholds": {
            n: float(v) for n, v in zip(names, bundle.uncertainty_thresholds) if np.isfinite(v)
        },
        "episodes": episodes,
        "seed": seed,
        "forced_switch_episodes": int(len(ok)),
        "forced_switch_data": str(data) if data else None,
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
    ap.add_argument(
        "--min-switch-step",
        default="0",
        help="comma-separated control steps K: thresholds over switches forced at step K or later",
    )
    ap.add_argument(
        "--data", help="a run's uncertainty_thresholds/uncertainty_data.json (skips simulating it)"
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
    try:
        ks = [int(x) for x in args.min_switch_step.split(",")]
    except ValueError:
        ap.error(f"--min-switch-step: not a comma-separated list of integers: {args.min_switch_step!r}")
    if any(k < 0 for k in ks):
        ap.error(f"--min-switch-step: control steps are >= 0, got {args.min_switch_step}")
    if args.data and not Path(args.data).is_file():
        ap.error(f"--data: no such file: {args.data}")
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
        min_switch_steps=ks,
        data=args.data,
    )
    if args.json:
        print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
