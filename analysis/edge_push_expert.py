"""How well can a scripted pusher that knows the properties do Edge Pushing, and what does it need
to know?

The closed-loop privileged expert is `drake_pns.envs.expert.EdgePushExpert` (its docstring says
what it does): it pushes the box along the line through its centre of mass and slows so that
the box stays on the pusher. A push along a line through the CoM does not turn the box (an
off-centre box pushed at its centre turns 86-120 deg over 30 cm, in the training and the
hydroelastic scene alike: `--line-probe`, docs/EXPERIMENTS.md, session 16). It reads what the
privileged task policy reads: the noisy observation, the true properties and the goal.

`--blind NAME,...` tells the expert the mid-range value of those properties instead of the
truth: how much the task depends on knowing them, for this pusher.

    python analysis/edge_push_expert.py --episodes 300 --seed 11 --json
    python analysis/edge_push_expert.py --episodes 300 --seed 11 --start-probability 1.0
    python analysis/edge_push_expert.py --episodes 300 --seed 11 --blind com_x,com_y
    python analysis/edge_push_expert.py --line-probe   # the centre push against the CoM-line push

Environment: the Edge Pushing preset's task-policy training environment (free box on area
feet, 1/168 s, the arm's response, randomised starts), the nominal target, `--start-probability`
of the starts from the canonical probe (EnvConfig.exploration_start_probability). Episode i
draws from one generator of `--seed`, so runs with different `--blind` see the same first
object and drift apart afterwards (the noise draws follow the episode lengths).
"""

import argparse
import json
import sys
import time
from dataclasses import replace

import numpy as np


def run(episodes, seed, *, start_probability=0.0, blind=(), progress=None):
    """Episodes of the expert in the preset's training environment -> summary dict (success,
    failures, by CoM offset and friction) and per-episode arrays."""
    from drake_pns.envs.drake_env import ManipulationEnv
    from drake_pns.envs.expert import EdgePushExpert
    from drake_pns.training.pipeline import PipelineConfig

    cfg = PipelineConfig.for_task("edge_pushing").resolved()
    env_cfg = replace(
        cfg.task_policy.vec.env,
        mode="task",
        exploration_start_probability=start_probability,
        goal_conditioned=False,
    )
    env = ManipulationEnv(env_cfg)
    pset = env.property_set
    for name in blind:
        pset.index(name)  # an unknown name raises here, naming it
    expert = EdgePushExpert(1)
    rng = np.random.default_rng(seed)
    success, failure, props = np.zeros(episodes, bool), np.zeros(episodes, bool), []
    start = time.perf_counter()
    for i in range(episodes):
        obs = env.reset(rng)
        expert.reset()
        truth = env.properties
        told = truth.copy()
        for name in blind:
            k = pset.index(name)
            told[k] = 0.5 * (pset.low[k] + pset.high[k])
        for _ in range(env.horizon_steps):
            result = env.step(expert(obs[None], told[None], env.target[None])[0])
            obs = result.obs
            if result.terminated or result.truncated:
                break
        success[i], failure[i] = result.success, result.failure
        props.append(truth)
        if progress:
            progress(i + 1)
    props = np.array(props)
    off = np.abs(props[:, pset.index("com_y")]) > 0.02
    slippery = props[:, pset.index("dynamic_friction")] < 0.1
    return {
        "episodes": episodes,
        "seed": seed,
        "start_probability": start_probability,
        "blind": list(blind),
        "success_rate": float(success.mean()),
        "failure_rate": float(failure.mean()),
        "success_rate_com_y_over_2cm": float(success[off].mean()) if off.any() else None,
        "episodes_com_y_over_2cm": int(off.sum()),
        "success_rate_mu_d_under_0.1": float(success[slippery].mean()) if slippery.any() else None,
        "wall_s": round(time.perf_counter() - start, 1),
    }


def line_probe(com_ys=(0.0, 0.02, 0.035), speed=0.3, duration=1.0, fidelities=("training", "hifi")):
    """A 30 cm push along +x at `speed` [m/s] for `duration` [s] with the pusher at the box's
    centre line and on the line through its CoM, in the training scene (the preset's physics)
    and the hydroelastic one (`drake_pns.scene.checks.push_to_rest`, mass 0.3 kg, mu 0.2, the
    pusher 1 cm behind): {"<scene>/<com_y mm>/<centre|com>": (yaw turned [deg], x travelled
    [m], y [m])}; `fidelities`: which of the two scenes."""
    from drake_pns.scene.checks import COM_START, push_to_rest
    from drake_pns.scene.sim import SceneSim
    from drake_pns.training.pipeline import PipelineConfig

    physics = PipelineConfig.for_task("edge_pushing").physics
    scenes = {
        "training": dict(
            object_joint=physics.object_joint, object_feet=physics.object_feet, time_step=physics.time_step
        ),
        "hifi": {},
    }
    out = {}
    for fidelity in fidelities:
        sim = SceneSim("edge_pushing", fidelity, **scenes[fidelity])
        for com_y in com_ys:
            for where, pusher_y in (("centre", 0.0), ("com", com_y)):
                yaw, (x, y), _ = push_to_rest(
                    sim, com_y, speed, duration, duration + 1.0, pusher_y=pusher_y, mass=0.3, gap=0.01
                )
                out[f"{fidelity}/{1000 * com_y:.0f}mm/{where}"] = (
                    round(yaw, 1),
                    round(float(x - COM_START[0]), 3),
                    round(float(y), 4),
                )
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=300)
    ap.add_argument("--seed", type=int, default=11)
    ap.add_argument("--start-probability", type=float, default=0.0, help="share of probed starts, 0-1")
    ap.add_argument("--blind", default="", help="comma-separated properties told at mid-range")
    ap.add_argument("--json", action="store_true", help="print the summary as one JSON line at the end")
    ap.add_argument("--line-probe", action="store_true", help="only the centre vs CoM-line push comparison")
    args = ap.parse_args(argv)
    if args.line_probe:
        print(json.dumps(line_probe()))
        return 0
    if args.episodes < 1:
        ap.error(f"--episodes must be >= 1, got {args.episodes}")
    if not 0.0 <= args.start_probability <= 1.0:
        ap.error(f"--start-probability lies in [0, 1], got {args.start_probability}")
    from drake_pns.properties import property_set

    blind = tuple(b for b in args.blind.split(",") if b)
    names = property_set("edge_pushing").names
    unknown = [b for b in blind if b not in names]
    if unknown:
        ap.error(f"--blind: unknown properties {', '.join(unknown)}; properties: {', '.join(names)}")
    summary = run(args.episodes, args.seed, start_probability=args.start_probability, blind=blind)
    print(json.dumps(summary) if args.json else summary)
    return 0


if __name__ == "__main__":
    sys.exit(main())
