"""How many Striking objects can the arm-limited pusher strike into the target at all?

The privileged strike expert (drake_pns.envs.expert, the task policy's warm start) strikes each
object once per slide-factor scale of a grid (the scale multiplies the speed the slide model
asks for, within the speed the pusher can reach in the room it has); an object counts as
feasible when any scale lands it. The best-of-grid rate bounds what a one-strike policy reaches
in this training simulator (the arm's response included, EnvConfig.arm_response), per
dynamic-friction bin. Objects: episode i draws from default_rng([seed, i]).

    python analysis/strike_feasibility.py --objects 120 --json
    python analysis/strike_feasibility.py --objects 120 --start-probability 1.0   # probed scenes
    python analysis/strike_feasibility.py --objects 120 --target-x 0.30           # a nearer target

Without --slide-model the expert's slide model is calibrated first, as the task-policy stage
does (two rounds, 1-2 min here); --slide-model takes a run's
task_policy/warm_start/slide_model.json.
"""

import argparse
import json
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np

SCALES = (1.0, 0.7, 0.8, 0.9, 1.1, 1.2, 1.35, 1.5, 1.7)
"""Slide-factor scales tried per object (1 = the calibrated model)."""
MU_BINS = ((0.05, 0.15), (0.15, 0.25), (0.25, 0.30))


def feasibility(env_config, model, *, objects, seed, scales=SCALES, target=None):
    """-> dict: per-object success at each scale ((objects, scales) bools), the objects'
    dynamic friction, and the rates (scale 1 and best of grid, overall and per MU_BINS bin)."""
    from drake_pns.envs.drake_env import ManipulationEnv
    from drake_pns.envs.expert import StrikeExpert

    env = ManipulationEnv(env_config)
    mu_index = env.property_set.index("dynamic_friction")
    hits, mu = np.zeros((objects, len(scales)), dtype=bool), np.zeros(objects)
    for i in range(objects):
        for j, scale in enumerate(scales):
            obs = env.reset(np.random.default_rng([seed, i]), target=target)
            expert = StrikeExpert(1, model)
            expert.reset()
            expert.speed_scale[0] = scale
            for _ in range(env.horizon_steps):
                result = env.step(expert(obs[None], env.properties[None], env.target[None])[0])
                obs = result.obs
                if result.terminated or result.truncated:
                    break
            hits[i, j] = bool(result.success)
        mu[i] = env.properties[mu_index]

    def rates(mask):
        n = int(mask.sum())
        return {
            "objects": n,
            "expert": float(hits[mask, scales.index(1.0)].mean()) if n else None,
            "best_of_grid": float(hits[mask].any(axis=1).mean()) if n else None,
        }

    bins = {f"[{lo}, {hi}]": rates((mu >= lo) & (mu <= hi)) for lo, hi in MU_BINS}
    return {"hits": hits, "dynamic_friction": mu, "all": rates(np.ones(objects, dtype=bool)), "bins": bins}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--config", default="models/checkpoints/striking/config.yaml", help="a Striking run's config.yaml"
    )
    ap.add_argument("--slide-model", help="slide_model.json of a run (default: calibrate one now)")
    ap.add_argument("--objects", type=int, default=120)
    ap.add_argument("--seed", type=int, default=9090)
    ap.add_argument(
        "--start-probability", type=float, default=0.0, help="EnvConfig.exploration_start_probability"
    )
    ap.add_argument("--target-x", type=float, help="a fixed target (x, 0) [m] instead of the task's")
    ap.add_argument("--scales", default=",".join(str(s) for s in SCALES))
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)

    from drake_pns.config import load_config
    from drake_pns.envs.expert import SlideModel
    from drake_pns.training.pipeline import PipelineConfig
    from drake_pns.training.task_policy import calibrate_expert

    cfg = load_config(PipelineConfig, args.config).resolved()
    if cfg.task != "striking":
        print(f"{args.config}: a {cfg.task} run; the strike expert is for striking", file=sys.stderr)
        return 2
    env_config = replace(cfg.task_policy.vec.env, exploration_start_probability=args.start_probability)
    if args.slide_model:
        data = json.loads(Path(args.slide_model).read_text())
        model = SlideModel.from_dict(data.get("model", data))
    else:  # as the run's task-policy stage calibrates it (same starts, same seed)
        model, _ = calibrate_expert(cfg.task_policy, log=lambda m: None)
    scales = tuple(float(s) for s in args.scales.split(","))
    if 1.0 not in scales:
        scales = (1.0, *scales)
    target = None if args.target_x is None else (args.target_x, 0.0)
    out = feasibility(env_config, model, objects=args.objects, seed=args.seed, scales=scales, target=target)
    summary = {
        "objects": args.objects,
        "seed": args.seed,
        "start_probability": args.start_probability,
        "target_x_m": args.target_x,
        "scales": list(scales),
        "all": out["all"],
        "by_dynamic_friction": out["bins"],
    }
    a = out["all"]
    print(f"expert (scale 1): {a['expert']:.3f}   best of {len(scales)} scales: {a['best_of_grid']:.3f}")
    for name, b in out["bins"].items():
        if b["objects"]:
            print(
                f"  mu_d {name}: {b['objects']} objects, expert {b['expert']:.3f}, best {b['best_of_grid']:.3f}"
            )
    if args.json:
        print(json.dumps(summary))
    return 0


if __name__ == "__main__":
    sys.exit(main())
