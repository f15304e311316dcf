"""How well can a scripted pusher that knows the properties do Edge Pushing, and what does it need
to know?

A closed-loop privileged expert (not used by training yet): it lines the pusher up behind the
box on the line from the box's centre of mass (world, from the true com_x / com_y and the
observed yaw) to where the CoM must end for the box's centre to rest on the target, pushes
along that line at most V_MAX, keeps the pusher on it (lateral P term), and slows so that the
box decelerates at DECEL_FRACTION x mu_d g, less than the table alone would brake it, so the
box stays on the pusher and stops where the pusher stops. A push along a line through the CoM
does not turn the box (an off-centre box pushed at its centre turns 86-120 deg over 30 cm, in
the training and the hydroelastic scene alike: docs/EXPERIMENTS.md, session 16). When the box
turns away or the pusher slips off, it steps back and lines up again. It reads what the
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
import math
import sys
import time
from dataclasses import replace

import numpy as np

V_MAX = 0.3
"""Largest push speed [m/s]."""
DECEL_FRACTION = 0.5
"""The push slows at this fraction of mu_d g: the box, braked harder by the table, stays on it."""
LATERAL_GAIN = 6.0
"""[1/s] on the pusher's distance from the line through the CoM."""
LINE_UP_GAP = 0.02
"""[m] between the pusher and the box at the line-up point."""
HOLD_DISTANCE = 0.1
"""[m] the push direction is held over the last this far: observation noise turns it near the goal."""
LOST_LATERAL = 0.03
"""[m] off the line: the box has turned away, line up again."""
APPROACH, PUSH, STOP = 0, 1, 2


def _rot(yaw):
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s], [s, c]])


class EdgePushExpert:
    """One environment's expert: `reset()` at each episode, then `__call__(obs, props, goal)` ->
    pusher velocity [m/s] (2,); obs (5,) [box x, y, yaw, pusher x, y], props (P,) physical."""

    def __init__(self, task="edge_pushing"):
        from drake_pns import layout
        from drake_pns.tasks import get_task

        self.task = get_task(task)
        if not self.task.object_can_fall or self.task.object.kind != "box":
            raise ValueError(f"the push expert is for edge_pushing, not {task!r}")
        self.half = np.array(self.task.object.size[:2]) / 2.0
        self.pusher_radius = layout.PUSHER_RADIUS
        self.gravity = layout.GRAVITY
        pset = self.task.property_set
        self._idx = {n: pset.index(n) for n in ("com_x", "com_y", "dynamic_friction")}
        self.reset()

    def reset(self):
        self.phase, self.direction, self.lost = APPROACH, None, False

    def __call__(self, obs, props, goal):
        box, yaw, pusher = obs[0:2], obs[2], obs[3:5]
        R = _rot(yaw)
        com = np.array([props[self._idx["com_x"]], props[self._idx["com_y"]]])
        mu = props[self._idx["dynamic_friction"]]
        c = box + R @ com  # the CoM now (world)
        end = goal + R @ com  # where the CoM rests when the centre is on the goal
        dist = float(np.linalg.norm(end - c))
        a = (end - c) / max(dist, 1e-6)
        n = np.array([-a[1], a[0]])
        # from the CoM along -a to the box's boundary (box frame), then the pusher's centre
        back = R.T @ (-a)
        reach = min(
            (math.copysign(self.half[k], back[k]) - com[k]) / back[k] for k in range(2) if abs(back[k]) > 1e-9
        )
        contact = c - a * (reach + self.pusher_radius)
        if self.phase == APPROACH:
            to_lineup = contact - a * LINE_UP_GAP - pusher
            if np.linalg.norm(to_lineup) < 0.006:
                self.phase = PUSH
            elif self.lost and float((pusher - c) @ a) > -(reach + self.pusher_radius + 0.005):
                # beside or ahead of the box: step back and sideways first, not through it
                side = np.sign(float((pusher - c) @ n)) or 1.0
                return 0.25 * (-a + side * n) / math.sqrt(2.0)
            else:
                self.lost = False
                v = 8.0 * to_lineup
                return v * min(1.0, 0.3 / max(float(np.linalg.norm(v)), 1e-9))
        if self.phase == PUSH:
            if dist > HOLD_DISTANCE or self.direction is None:
                self.direction = a
            a = self.direction
            n = np.array([-a[1], a[0]])
            along = float((end - c) @ a)
            speed = min(V_MAX, math.sqrt(2.0 * DECEL_FRACTION * mu * self.gravity * max(along - 0.005, 0.0)))
            if speed < 0.02:
                self.phase = STOP
                return np.zeros(2)
            lateral = float((pusher - c) @ n)
            if abs(lateral) > LOST_LATERAL or float((c - pusher) @ a) < 0.0:
                self.phase, self.direction, self.lost = APPROACH, None, True
                return np.zeros(2)
            return speed * a - LATERAL_GAIN * lateral * n
        return np.zeros(2)


def run(episodes, seed, *, start_probability=0.0, blind=(), progress=None):
    """Episodes of the expert in the preset's training environment -> summary dict (success,
    failures, by CoM offset and friction) and per-episode arrays."""
    from drake_pns.envs.drake_env import ManipulationEnv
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
    expert = EdgePushExpert()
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
            result = env.step(expert(obs, told, env.target) / env.layout.max_pusher_speed)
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
    and the hydroelastic one: {"<scene>/<com_y mm>/<centre|com>": (yaw turned [deg], x
    travelled [m], y [m])} (mass 0.3 kg, mu 0.2); `fidelities`: which of the two scenes."""
    from drake_pns import layout
    from drake_pns.scene.checks import COM_START, _props
    from drake_pns.scene.sim import SceneSim
    from drake_pns.tasks import get_task
    from drake_pns.training.pipeline import PipelineConfig

    task = get_task("edge_pushing")
    physics = PipelineConfig.for_task("edge_pushing").physics
    scenes = {
        "training": dict(object_joint=physics.object_joint, object_feet=physics.object_feet, time_step=physics.time_step),
        "hifi": {},
    }
    out = {}
    for fidelity in fidelities:
        kwargs = scenes[fidelity]
        sim = SceneSim(task.name, fidelity, **kwargs)
        for com_y in com_ys:
            for where, pusher_y in (("centre", 0.0), ("com", com_y)):
                props = _props(task.property_set, com_y=com_y, mass=0.3, dynamic_friction=0.2, static_friction=0.2)
                behind = COM_START[0] - (task.object.half_extent + layout.PUSHER_RADIUS + 0.01)
                sim.reset(props, (*COM_START, 0.0), (behind, pusher_y))
                sim.command((speed, 0.0))
                t, dt, yaw, prev = 0.0, 1.0 / 24.0, 0.0, sim.object_pose()[2]
                while t < duration + 1.0:
                    sim.advance(dt)
                    t += dt
                    if t >= duration - 1e-9:
                        sim.command((0.0, 0.0))
                    cur = sim.object_pose()[2]
                    yaw += (cur - prev + np.pi) % (2 * np.pi) - np.pi
                    prev = cur
                x, y = sim.object_pose()[:2]
                out[f"{fidelity}/{1000 * com_y:.0f}mm/{where}"] = (
                    round(float(np.degrees(yaw)), 1),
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
