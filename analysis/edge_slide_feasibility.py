"""Edge Pushing read as "the same setup as Striking": can the arm-limited pusher release the box
short of the target and let it slide to the edge, and does it then need the box's properties?

The paper's Edge Pushing "uses the same setup as Striking, with the puck replaced by a fixed-size
box", and Striking's workspace ends short of its target. Until 2026-12-22 our
`layout.EDGE_PUSHING` let the pusher reach x = 0.75 m, past the target at 0.72 m, so a careful
pusher carried the box to rest there (0.973 told no property, docs/EXPERIMENTS.md session 16).
This probe measured where the workspace should end instead (session 17; its 0.60 m row needs
the workspace of before, commit f34fd73); it ends at 0.55 m since. A scripted pusher lines up
behind the box on the line through its CoM and strikes as `drake_pns.envs.expert.EdgeStrikeExpert`
does, at one constant command speed v of a grid instead of its slide model's, and stops so
that it stays short of `--release-x` (its axis; the box slides on alone), in the Edge Pushing
preset's training scene (free box on area feet, 1/168 s, the deployed arm's response, which
caps the tip speed: models/calibration/arm_response_edge_pushing.json). Each object is tried at
every speed of a grid, from the nominal start:

- `oracle`: an object counts when any speed lands it (what a pusher that knows the properties
  can do, at best);
- `best_single_speed`: the one speed that lands most objects (a pusher that knows nothing);
- both per dynamic-friction bin.

A task that needs friction has a wide oracle-to-single gap; a feasible one an oracle near 1.
`--expert N` runs the calibrated privileged `EdgeStrikeExpert` instead (N episodes per
release x), told every property, and blind to friction, to the CoM and to both.

    python analysis/edge_slide_feasibility.py --release-x 0.45,0.50,0.55 --objects 100 --json
    python analysis/edge_slide_feasibility.py --release-x 0.55 --expert 300 --json
"""

import argparse
import json
import sys
import time
from dataclasses import replace

import numpy as np

SPEEDS = (0.2, 0.25, 0.3, 0.35, 0.4, 0.45, 0.5, 0.55, 0.6)
"""Command speeds tried per object [m/s] (the task's max_pusher_speed is 0.6 m/s)."""
MU_BINS = ((0.05, 0.1), (0.1, 0.2), (0.2, 0.3))


def release_episode(env, obs, speed, release_x):
    """One line-up, push at `speed` [m/s] and stop short of `release_x` [m] (EdgeStrikeExpert's
    strike at a speed of ours instead of its slide model's); -> (success, failure, the box's
    final x [m]). The episode ends at the task's own outcome, or when the pusher has stopped
    and the box rests."""
    from drake_pns.envs.expert import STOP, EdgeStrikeExpert

    class FixedSpeed(EdgeStrikeExpert):
        def strike_speed(self, i, box, pusher, goal, direction, features):
            return speed, self.carry(speed, pusher, direction)

    expert = FixedSpeed(1, release_x=release_x)
    expert.reset()
    stopped_at, result = None, None
    for step in range(env.horizon_steps):
        result = env.step(expert(obs[None], env.properties[None], env.target[None])[0])
        obs = result.obs
        if result.terminated or result.truncated:
            break
        if expert.phase[0] == STOP:
            stopped_at = step if stopped_at is None else stopped_at
            v = env.sim.object_velocity()
            if step - stopped_at > 3 and np.hypot(v[0], v[1]) < 0.01:
                break
    return bool(result.success), bool(result.failure), float(env.sim.object_pose()[0])


def _rates(hits, best, mask):
    """Oracle (any speed) and single-speed (column `best`) success over the objects in `mask`."""
    n = int(mask.sum())
    return {
        "objects": n,
        "oracle": float(hits[mask].any(axis=1).mean()) if n else None,
        "best_single_speed": float(hits[mask, best].mean()) if n else None,
    }


def feasibility(release_xs, *, objects, seed, speeds=SPEEDS, progress=None):
    from drake_pns.envs.drake_env import ManipulationEnv
    from drake_pns.training.pipeline import PipelineConfig

    cfg = PipelineConfig.for_task("edge_pushing").resolved()
    env_cfg = replace(
        cfg.task_policy.vec.env,
        mode="task",
        randomize_initial_state=False,
        exploration_start_probability=0.0,
        goal_conditioned=False,
    )
    env = ManipulationEnv(env_cfg)
    mu_k = env.property_set.index("dynamic_friction")
    out = {}
    for release_x in release_xs:
        hits = np.zeros((objects, len(speeds)), dtype=bool)
        falls = np.zeros((objects, len(speeds)), dtype=bool)
        final_x = np.zeros((objects, len(speeds)))
        mu = np.zeros(objects)
        start = time.perf_counter()
        for i in range(objects):
            for j, v in enumerate(speeds):
                obs = env.reset(np.random.default_rng([seed, i]))
                hits[i, j], falls[i, j], final_x[i, j] = release_episode(env, obs, v, release_x)
            mu[i] = env.properties[mu_k]
            if progress:
                progress(release_x, i + 1)
        best = int(hits.sum(axis=0).argmax())
        out[f"{release_x:.3f}"] = {
            **_rates(hits, best, np.ones(objects, dtype=bool)),
            "best_single_speed_m_per_s": speeds[best],
            "success_by_speed": [round(float(h), 3) for h in hits.mean(axis=0)],
            "fall_by_speed": [round(float(f), 3) for f in falls.mean(axis=0)],
            "final_x_mean_by_speed_m": [round(float(x), 3) for x in final_x.mean(axis=0)],
            "by_dynamic_friction": {
                f"[{lo}, {hi}]": _rates(hits, best, (mu >= lo) & (mu <= hi)) for lo, hi in MU_BINS
            },
            "wall_s": round(time.perf_counter() - start, 1),
        }
    return out


def expert_run(release_x, *, episodes, seed, calibration_episodes=300, blinds=((),), start_probability=0.0):
    """The privileged `EdgeStrikeExpert` releasing short of `release_x` [m]: its slide model
    calibrated on two rounds of `calibration_episodes` (as the task-policy stage calibrates the
    strike expert), then `episodes` one-shot episodes of the preset's task-policy environment
    (randomised starts, `start_probability` of them probed) per entry of `blinds` (property
    names told at mid-range instead of the truth). -> dict."""
    from drake_pns.envs.drake_env import ManipulationEnv
    from drake_pns.envs.expert import EdgeStrikeExpert, calibrate_slide_model
    from drake_pns.training.pipeline import PipelineConfig

    cfg = PipelineConfig.for_task("edge_pushing").resolved()
    env_cfg = replace(
        cfg.task_policy.vec.env,
        mode="task",
        exploration_start_probability=start_probability,
        goal_conditioned=False,
    )
    start = time.perf_counter()
    model, calibration = calibrate_slide_model(
        env_cfg,
        rounds=((calibration_episodes, 0.6, 1.5), (calibration_episodes, 0.85, 1.15)),
        seed=seed + 17,
        expert=lambda n, m: EdgeStrikeExpert(n, m, release_x=release_x),
    )
    env = ManipulationEnv(env_cfg)
    pset = env.property_set
    out = {"release_x_m": release_x, "calibration": calibration["rounds"], "episodes": episodes}
    for blind in blinds:
        rng = np.random.default_rng(seed)
        expert = EdgeStrikeExpert(1, model, release_x=release_x)
        success = falls = 0
        for _ in range(episodes):
            obs = env.reset(rng)
            expert.reset()
            told = env.properties.copy()
            for name in blind:
                k = pset.index(name)
                told[k] = 0.5 * (pset.low[k] + pset.high[k])
            for _ in range(env.horizon_steps):
                result = env.step(expert(obs[None], told[None], env.target[None])[0])
                obs = result.obs
                if result.terminated or result.truncated:
                    break
            success += int(result.success)
            falls += int(result.failure)
        out["told everything" if not blind else "blind " + ",".join(blind)] = {
            "success_rate": success / episodes,
            "failure_rate": falls / episodes,
        }
    out["wall_s"] = round(time.perf_counter() - start, 1)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "--release-x", default="0.45,0.50,0.55", help="pusher x [m] to stop short of, comma-separated"
    )
    ap.add_argument("--objects", type=int, default=100)
    ap.add_argument("--seed", type=int, default=9090)
    ap.add_argument("--speeds", default=",".join(str(s) for s in SPEEDS), help="command speeds [m/s]")
    ap.add_argument("--json", action="store_true", help="print the summary as one JSON line at the end")
    ap.add_argument(
        "--expert",
        type=int,
        default=0,
        metavar="EPISODES",
        help="instead: the calibrated EdgeStrikeExpert on this many episodes per --release-x, told "
        "everything, blind to friction, blind to the CoM, blind to both",
    )
    ap.add_argument(
        "--start-probability", type=float, default=0.0, help="--expert: share of probed starts, 0-1"
    )
    args = ap.parse_args(argv)
    if args.objects < 1:
        ap.error(f"--objects must be >= 1, got {args.objects}")
    try:
        release_xs = tuple(float(x) for x in args.release_x.split(","))
        speeds = tuple(float(s) for s in args.speeds.split(","))
    except ValueError as err:
        ap.error(f"--release-x / --speeds take comma-separated numbers ({err})")
    from drake_pns.layout import EDGE_PUSHING

    ws = EDGE_PUSHING.pusher_workspace
    bad = [x for x in release_xs if not ws.x_min < x <= ws.x_max]
    if bad:
        ap.error(f"--release-x {bad} outside the workspace's x range ({ws.x_min}, {ws.x_max}] m")
    if any(not 0.0 < s <= EDGE_PUSHING.max_pusher_speed for s in speeds):
        ap.error(f"--speeds lie in (0, {EDGE_PUSHING.max_pusher_speed}] m/s, got {list(speeds)}")
    if args.expert:
        blinds = ((), ("dynamic_friction", "static_friction"), ("com_x", "com_y"))
        blinds += (blinds[1] + blinds[2],)
        for x in release_xs:
            r = expert_run(
                x,
                episodes=args.expert,
                seed=args.seed,
                blinds=blinds,
                start_probability=args.start_probability,
            )
            print(json.dumps(r) if args.json else r)
        return 0
    out = feasibility(
        release_xs,
        objects=args.objects,
        seed=args.seed,
        speeds=speeds,
        progress=lambda x, n: (
            print(f"release x {x:.3f} m: {n}/{args.objects} objects", file=sys.stderr)
            if n % 20 == 0
            else None
        ),
    )
    for x, r in out.items():
        print(
            f"release x {x} m: oracle {r['oracle']:.3f}, best single speed "
            f"({r['best_single_speed_m_per_s']} m/s) {r['best_single_speed']:.3f}  [{r['wall_s']} s]"
        )
        for name, b in r["by_dynamic_friction"].items():
            if b["objects"]:
                print(
                    f"  mu_d {name}: {b['objects']} objects, oracle {b['oracle']:.3f}, single {b['best_single_speed']:.3f}"
                )
        print(f"  success by speed {r['success_by_speed']}, falls {r['fall_by_speed']}")
    if args.json:
        print(
            json.dumps({"objects": args.objects, "seed": args.seed, "speeds": list(speeds), "release_x": out})
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
