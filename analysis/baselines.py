"""Baselines for one-shot success, measured on the same episodes as `pns evaluate` (episode i
draws everything from default_rng([seed, i])):

- ``no_exploration``: the switch forced at step 0, so the task policy acts on the estimator's
  estimate after one observation (its prior: nothing has been poked yet);
- ``fixed_time``: the switch forced at a fixed time (``--fixed-time``, default the bundle's
  minimum exploration time, or 1.0 s for a bundle without one), whatever the uncertainty;
- ``privileged``: the task policy with the true properties from the nominal start (no
  exploration; ``drake_pns.training.task_policy.evaluate_task_policy``, its own episode draw).

Prints one JSON object as the last line: per baseline ``success_rate`` and its 95 % interval.

    python analysis/baselines.py --checkpoints models/checkpoints/striking --task striking \\
        --episodes 500 --seed 20261213
"""

import argparse
import json
import sys

from drake_pns.bundle import BundleError, load_bundle
from drake_pns.evaluation import run_episodes, summarize
from drake_pns.tasks import TASKS, get_task

DEFAULT_FIXED_TIME_S = 1.0  # [s], the fixed switch for a bundle without a minimum exploration time


def baselines(checkpoints, task, episodes, seed, fixed_time=None, workers=0):
    bundle = load_bundle(checkpoints, task)
    fixed = (bundle.min_exploration_time_s or DEFAULT_FIXED_TIME_S) if fixed_time is None else fixed_time
    out = {}
    for name, step in (("no_exploration", 0), ("fixed_time", get_task(task).control_steps(fixed))):
        records = run_episodes(
            bundle, episodes=episodes, seed=seed, switch_steps=[step] * episodes, workers=workers
        )
        s = summarize(records, task, "training", 0.0)
        out[name] = {
            "switch_step": step,
            "success_rate": s["success_rate"],
            "success_rate_ci95": s["success_rate_ci95"],
            "per_property_rmse": s["per_property_rmse"],
        }
    from drake_pns.training.task_policy import evaluate_task_policy

    r = evaluate_task_policy(
        bundle.task_policy, task, episodes=episodes, seed=seed, num_workers=workers, physics=bundle.physics
    )
    out["privileged"] = {"success_rate": r["success_rate"], "episodes": r["episodes"]}
    return {"task": task, "checkpoints": str(checkpoints), "episodes": episodes, "seed": seed, **out}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--checkpoints", required=True, help="a deploy / models/checkpoints/<task> folder")
    ap.add_argument("--task", default="striking", choices=list(TASKS))
    ap.add_argument("--episodes", type=int, default=500)
    ap.add_argument("--seed", type=int, default=20261213)
    ap.add_argument(
        "--fixed-time",
        type=float,
        default=None,
        help="[s]; default the bundle's minimum exploration time (1.0 s without one)",
    )
    ap.add_argument("--workers", type=int, default=0)
    args = ap.parse_args(argv)
    try:
        result = baselines(
            args.checkpoints, args.task, args.episodes, args.seed, args.fixed_time, args.workers
        )
    except BundleError as err:  # a missing or mismatched checkpoint folder
        print(f"baselines: error: {err}", file=sys.stderr)
        return 2
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
