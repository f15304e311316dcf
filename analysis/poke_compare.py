"""The explorer's poke in the three worlds: the training scene, the hydroelastic scene with the
planar pusher (hifi) and the deployed iiwa diagram, on the same objects.

For each object (properties from default_rng([seed, i])) the shipped explorer runs its first
`--steps` control steps deterministically in each world (closed loop, so the paths may part).
Per world: the tip's path length [m], the object's displacement [m], the dynamic-friction
estimate at the last step (normalised), and the object-to-tip speed ratio right after contact
(object displacement over the two control steps after it first moves, over the tip's in the
same steps: about 1 for a push that carries the object, above 1 when the contact launches it).

    python analysis/poke_compare.py --task edge_pushing --objects 10 --steps 14 --json
"""

import argparse
import json
import sys
from pathlib import Path

import numpy as np

WORLDS = ("training", "hifi", "iiwa")


def contact_speed_ratio(tip, obj, moved=1e-3):
    """Object displacement over the two steps after it first moves by more than `moved` [m],
    over the tip's displacement in those steps (nan if it never moves or the tip stands)."""
    d = np.linalg.norm(obj - obj[0], axis=1)
    first = np.flatnonzero(d > moved)
    if first.size == 0 or first[0] + 2 >= len(obj):
        return float("nan")
    c = first[0] - 1  # the last step before it moved
    tip_d = np.linalg.norm(tip[c + 2] - tip[c])
    return float(np.linalg.norm(obj[c + 2] - obj[c]) / tip_d) if tip_d > 1e-6 else float("nan")


def _simulated(env, bundle, props, steps, seed):
    """(tip (K+1, 2), object (K+1, 2), estimates (K, P)) of the explorer in `env` (a
    ManipulationEnv, reset here)."""
    import torch

    from drake_pns.evaluation import _estimate, _t

    obs = env.reset(np.random.default_rng(seed), props)
    hidden, state = bundle.exploration_policy.initial_hidden(1), bundle.estimator.initial_state(1)
    tip, obj, est = [env.sim.pusher_xy().copy()], [env.sim.object_pose()[:2].copy()], []
    with torch.inference_mode():
        for _ in range(steps):
            e, _, state = _estimate(bundle, obs, state)
            est.append(e)
            action, _, _, hidden = bundle.exploration_policy.act(_t(obs), hidden, deterministic=True)
            obs = env.step(action[0].numpy()).obs
            tip.append(env.sim.pusher_xy().copy())
            obj.append(env.sim.object_pose()[:2].copy())
    return np.array(tip), np.array(obj), np.array(est)


def compare(bundle, objects, steps, seed=99, log=print):
    """{summary: per world means, per_object: rows} over `objects` objects, `steps` steps."""
    from drake_pns.deploy.diagram import BuildDeployedDiagram, run_episode
    from drake_pns.envs.drake_env import ManipulationEnv
    from drake_pns.evaluation import episode_env_config
    from drake_pns.properties import property_set

    pset = property_set(bundle.task)
    mu = pset.index("dynamic_friction")
    deployed = BuildDeployedDiagram(bundle.task, bundle)
    env_config = episode_env_config(bundle.task, bundle.time_cap_s, 0, bundle.physics)
    envs = {w: ManipulationEnv(env_config, fidelity=w) for w in WORLDS if w != "iiwa"}  # built once
    rows = []
    for i in range(objects):
        props = pset.sample(np.random.default_rng([seed, i]))
        row = {
            "object": i,
            "dynamic_friction": float(props[mu]),
            "truth_normalised": float(pset.normalize(props)[mu]),
        }
        for world in WORLDS:
            if world == "iiwa":
                lg = run_episode(deployed, props, seed=i)["log"]
                n = min(steps, int(np.argmax(lg["mode"] != lg["mode"][0])) or len(lg["mode"]))
                # the log's estimates are physical: back to normalised units
                est = np.array([pset.normalize(e) for e in lg["estimate"][:n]])
                tip, obj = lg["pusher_xy"][: n + 1], lg["object_xy"][: n + 1]
            else:
                tip, obj, est = _simulated(envs[world], bundle, props, steps, i)
            row[world] = {
                "steps": int(len(est)),
                "tip_path_m": float(np.linalg.norm(np.diff(tip, axis=0), axis=1).sum()),
                "object_displacement_m": float(np.linalg.norm(obj[-1] - obj[0])),
                "contact_speed_ratio": contact_speed_ratio(tip, obj),
                "estimate_normalised": float(est[-1][mu]),
            }
        rows.append(row)
        log(
            f"object {i}: mu_d {row['dynamic_friction']:.3f} | "
            + " | ".join(
                f"{w}: path {row[w]['tip_path_m']:.3f} m, moved {row[w]['object_displacement_m']:.3f} m, "
                f"ratio {row[w]['contact_speed_ratio']:.2f}, est {row[w]['estimate_normalised']:+.2f}"
                for w in WORLDS
            )
            + f" | truth {row['truth_normalised']:+.2f}"
        )
    summary = {
        w: {
            k: float(np.nanmean([r[w][k] for r in rows]))
            for k in ("tip_path_m", "object_displacement_m", "contact_speed_ratio")
        }
        for w in WORLDS
    }
    for w in WORLDS:
        err = np.array([r[w]["estimate_normalised"] - r["truth_normalised"] for r in rows])
        summary[w]["estimate_bias_normalised"] = float(err.mean())
    return {
        "task": bundle.task,
        "objects": objects,
        "steps": steps,
        "seed": seed,
        "summary": summary,
        "per_object": rows,
    }


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--task", default="edge_pushing")
    ap.add_argument("--checkpoints", help="bundle folder (default models/checkpoints/<task>)")
    ap.add_argument("--objects", type=int, default=10)
    ap.add_argument("--steps", type=int, default=14, help="exploration control steps compared")
    ap.add_argument("--seed", type=int, default=99)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    from drake_pns.bundle import BundleError, load_bundle

    folder = Path(
        args.checkpoints or Path(__file__).resolve().parent.parent / "models" / "checkpoints" / args.task
    )
    try:
        bundle = load_bundle(folder, args.task)
    except BundleError as err:
        print(f"poke_compare: error: {err}", file=sys.stderr)
        return 2
    result = compare(bundle, args.objects, args.steps, args.seed)
    print(json.dumps(result["summary"]))
    if args.json:
        print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
