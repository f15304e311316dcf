"""How much one canonical poke at speed v tells the estimator about dynamic friction.

For each speed: `--chunks` x `--envs` probe episodes of the Striking exploration preset
(`drake_pns.envs.scripted.ProbePolicy` at v, straight at the puck, then the pusher stops dead and
backs off) train a fresh estimator ensemble for `--epochs` NLL passes, as the exploration
stage's warm start does, and one more chunk, held out, measures the dynamic-friction error
(normalised units) per time step: its mean, the share above the task-informed threshold
(`--threshold`, the shipped Striking bundle's 0.28), and at the end of the exploration window
per fifth of the true friction. An episode whose puck leaves the exploration box (0.15 m
forward) ends as a failure and the next one starts, so fast pokes of slippery pucks count
against their speed. `--probe soft` measures the soft probe (EnvConfig.probe). Nothing is
trained for the pipeline; nothing is written.

    python analysis/probe_speed.py --speeds 0.3,0.45,0.6 --json
    python analysis/probe_speed.py --speeds 0.3 --probe soft --epochs 30 --json
"""

import argparse
import json
import sys
import time
from dataclasses import replace

import numpy as np

from drake_pns.config import PROBES

STEPS = (10, 14, 20, 30, 59)  # control steps at which the error is reported (0-based)


def measure(speed, env, cfg, *, chunks, epochs, threshold, probe_kind="hit", seed=4242):
    """The held-out dynamic-friction error of an estimator trained on probes at `speed` [m/s]."""
    import torch

    from drake_pns.bundle import make_estimator
    from drake_pns.envs.scripted import ProbePolicy
    from drake_pns.learning.estimator_training import fit_estimator
    from drake_pns.properties import property_set
    from drake_pns.tasks import get_task
    from drake_pns.training.exploration_stage import EXPLORATION_STEPS, collect_probe_rollouts

    pset = property_set("striking")
    j = pset.index("dynamic_friction")
    dt = get_task("striking").control_dt
    rng = np.random.default_rng(seed)
    probe = ProbePolicy("striking", env.num_envs, dt, (speed, speed), cfg.probe_angle_range, probe_kind)
    train = [collect_probe_rollouts(env, probe, rng, EXPLORATION_STEPS, pset) for _ in range(chunks)]
    held = collect_probe_rollouts(env, probe, rng, EXPLORATION_STEPS, pset)
    torch.manual_seed(seed)
    est = make_estimator("striking", cfg.estimator_kind, cfg.ensemble_size, seed=seed + 17)
    opt = torch.optim.Adam(est.parameters(), lr=cfg.estimator_learning_rate)
    fit_estimator(est, opt, train, epochs, cfg.estimator_minibatch_envs)
    with torch.no_grad():
        err = (est.forward_sequence(held["obs"], held["dones"]).mean - held["targets"]).abs()[..., j].numpy()
    truth = held["targets"][0, :, j].numpy()
    edges = np.linspace(-1.0, 1.0, 6)
    fifths = [(truth >= a) & (truth < b) for a, b in zip(edges[:-1], edges[1:])]
    return {
        "t_s": [round((k + 1) * dt, 3) for k in STEPS],
        "abs_error": [round(float(err[k].mean()), 3) for k in STEPS],
        "share_above_threshold": [round(float((err[k] > threshold).mean()), 3) for k in STEPS],
        "abs_error_at_end_by_friction_fifth": [
            round(float(err[-1][m].mean()), 3) if m.any() else None for m in fifths
        ],
        "episodes_ended_early": int(held["dones"][:-1].sum()),
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--speeds", default="0.3,0.45,0.6", help="comma-separated poke speeds [m/s]")
    ap.add_argument(
        "--probe",
        choices=PROBES,
        default="hit",
        help="the probe's kind (EnvConfig.probe, envs/scripted.ProbePolicy; 'hit' as before 2026-12-21)",
    )
    ap.add_argument("--envs", type=int, default=128, help="environments per chunk")
    ap.add_argument("--chunks", type=int, default=8, help="training chunks (envs episodes each)")
    ap.add_argument("--epochs", type=int, default=10)
    ap.add_argument("--threshold", type=float, default=0.28, help="dynamic friction's, normalised")
    ap.add_argument("--workers", type=int, default=0)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    from drake_pns.envs.vec_env import VecEnv
    from drake_pns.training.pipeline import PipelineConfig

    speeds = [float(v) for v in args.speeds.split(",")]
    if any(not 0.0 < v <= 1.2 for v in speeds):
        print("error: --speeds must lie in (0, 1.2] m/s (the pusher's limit)", file=sys.stderr)
        return 2
    cfg = PipelineConfig.for_task("striking").resolved().exploration
    vec = replace(cfg.vec, num_envs=args.envs, num_workers=args.workers, seed=777)
    out = {"threshold": args.threshold, "probe": args.probe, "speeds_m_s": {}}
    with VecEnv(vec) as env:
        for v in speeds:
            t0 = time.perf_counter()
            row = measure(
                v,
                env,
                cfg,
                chunks=args.chunks,
                epochs=args.epochs,
                threshold=args.threshold,
                probe_kind=args.probe,
            )
            out["speeds_m_s"][str(v)] = {**row, "wall_s": round(time.perf_counter() - t0, 1)}
            print(f"{v} m/s: {json.dumps(out['speeds_m_s'][str(v)])}", flush=True)
    if args.json:
        print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
