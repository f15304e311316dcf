"""How far a sensitivity threshold can be trusted: a parametric bootstrap of `sensitivity.json`.

The pipeline's stage 2 measures, per property, the task policy's success at 8 error levels with
`episodes_per_level` episodes each (60 in the presets) and fits a unimodal curve whose crossing
of p x its maximum is the threshold (drake_pns.sensitivity). With 60 episodes a level's success
rate is known to about +-0.06, and the crossing moves with it. This script redraws every level's
successes from a binomial with the measured rate (`--draws` times, `--trials-scale` x the
measured episodes per level, to ask what more episodes would buy), refits each draw exactly as
stage 2 does (same families, p, significance test) and prints, per property, the measured
threshold, the draws' median and 5-95 % interval and how many draws came out saturated. Nothing
is simulated and nothing is written.

    python analysis/threshold_bootstrap.py models/checkpoints/striking/sensitivity.json --json
    python analysis/threshold_bootstrap.py runs/striking_soft/sensitivity/sensitivity.json --trials-scale 4
"""

import argparse
import json
import sys
import warnings

import numpy as np


def bootstrap(path, *, draws=200, trials_scale=1.0, seed=0, names=None):
    """{property: {threshold, median, p05, p95, saturated_share}} for the properties `names`
    (default: those the file does not mark saturated) of the sensitivity file `path`."""
    from drake_pns.sensitivity import SensitivityData, load_sensitivity, sensitivity_thresholds

    result = load_sensitivity(path)
    rng = np.random.default_rng(seed)
    out = {}
    for prop in result.properties:
        data = prop.data
        if names is None and prop.saturated or names is not None and data.name not in names:
            continue
        trials = np.maximum(np.round(data.trials * trials_scale).astype(int), 1)
        values, saturated = [], 0
        for _ in range(draws):
            redrawn = SensitivityData(data.name, data.levels, rng.binomial(trials, data.success_rate), trials)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                fit = sensitivity_thresholds([redrawn], p=result.p, eps_max=result.eps_max).properties[0]
            saturated += bool(fit.saturated)
            values.append(fit.threshold)
        v = np.array(values)
        out[data.name] = {
            "threshold": round(float(prop.threshold), 3),
            "trials_per_level": int(trials[0]),
            "median": round(float(np.median(v)), 3),
            "p05": round(float(np.percentile(v, 5)), 3),
            "p95": round(float(np.percentile(v, 95)), 3),
            "saturated_share": round(saturated / draws, 3),
        }
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("sensitivity", help="a sensitivity.json (a bundle's or a run's)")
    ap.add_argument("--draws", type=int, default=200, help="bootstrap draws")
    ap.add_argument("--trials-scale", type=float, default=1.0, help="episodes per level x this")
    ap.add_argument("--properties", help="comma-separated names (default: the unsaturated ones)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", action="store_true", help="print the result as one JSON line")
    args = ap.parse_args(argv)
    if args.draws < 1 or args.trials_scale <= 0:
        print("error: --draws must be >= 1 and --trials-scale > 0", file=sys.stderr)
        return 2
    try:
        names = args.properties.split(",") if args.properties else None
        out = bootstrap(
            args.sensitivity, draws=args.draws, trials_scale=args.trials_scale, seed=args.seed, names=names
        )
    except (OSError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    for name, row in out.items():
        print(
            f"{name}: threshold {row['threshold']} from {row['trials_per_level']} episodes per level; "
            f"redrawn median {row['median']}, 5-95 % {row['p05']}-{row['p95']}, saturated {row['saturated_share']}"
        )
    if args.json:
        print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
