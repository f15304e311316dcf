"""Does CartPole need its properties at all? A model-based check, independent of PPO.

For each episode (properties from CARTPOLE.sample, start angle from U[-a, a]) a discrete-time
LQR is designed on the environment's own one-control-step map (finite differences of
CartPoleEnv at the upright, exact observations, 1/60 s) for the properties a design assumes,
and then balances the noisy environment (the paper's step and episodic noise) for 5 s. Designs:

- ``true``: the episode's properties (a privileged controller);
- ``nominal``: mid-range properties for every episode (a controller that knows nothing);
- ``<name>_wrong``: the true properties except `name`, set to the far end of its range from the
  truth (the largest error the sensitivity sweep can make in it).

If ``nominal`` and every ``_wrong`` design land as often as ``true``, a controller gains nothing
from knowing the properties in this setup, whatever learns it. Episode i of a setting draws from
default_rng([seed, i]); every design sees the same objects, start angles and noise.

    python analysis/cartpole_lqr_probe.py --episodes 200 --json
    python analysis/cartpole_lqr_probe.py --start-angles 0.25,0.785 --max-forces 100,30
"""

import argparse
import json
import sys
import time

import numpy as np


def parse_args(argv):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=200, help="episodes per setting and design")
    ap.add_argument("--seed", type=int, default=20261221)
    ap.add_argument("--start-angles", default="0.25", help="comma list of a [rad]: phi0 ~ U[-a, a]")
    ap.add_argument("--max-forces", default="100", help="comma list of the force at action 1 [N]")
    ap.add_argument("--designs", default="", help="comma list of designs to run (default: all)")
    ap.add_argument("--json", action="store_true", help="print one JSON line at the end")
    return ap.parse_args(argv)


def lqr_gain(env, properties):
    """The LQR (drake_pns.envs.cartpole_lqr's weights) on `env`'s measured control step."""
    from drake_pns.envs.cartpole_lqr import control_step_map, gain_of_map

    return gain_of_map(*control_step_map(env, properties))


def designs(pset):
    """name -> fn(true properties) -> the properties the design assumes."""
    nominal = pset.nominal()
    out = {"true": lambda p: p, "nominal": lambda p: nominal}
    for i, spec in enumerate(pset.specs):

        def wrong(p, i=i, spec=spec):
            q = p.copy()
            q[i] = spec.high if p[i] < 0.5 * (spec.low + spec.high) else spec.low
            return q

        out[f"{spec.name}_wrong"] = wrong
    return out


def success_by_design(episode, episodes, seed, start_angle, only=()):
    """{design: success rate} over `episodes` per design (all of `designs`, or those in
    `only`); episode i of every design draws from default_rng([seed, i]): the properties, then
    the start angle phi0 ~ U[-start_angle, start_angle], then whatever `episode(rng, props,
    assumed, phi0) -> bool` draws (the same objects and noise for every design)."""
    from drake_pns.properties import CARTPOLE

    result = {}
    for name, assumed in designs(CARTPOLE).items():
        if only and name not in only:
            continue
        successes = 0
        for i in range(episodes):
            rng = np.random.default_rng([seed, i])
            props = CARTPOLE.sample(rng)
            phi0 = rng.uniform(-start_angle, start_angle)
            successes += bool(episode(rng, props, assumed(props), phi0))
        result[name] = successes / episodes
    return result


def run_setting(start_angle, max_force, episodes, seed, only=()):
    from drake_pns.envs.cartpole import CartPoleEnv

    exact = CartPoleEnv(observation_noise=False, max_force=max_force)
    noisy = CartPoleEnv(observation_noise=True, max_force=max_force)

    def episode(rng, props, assumed, phi0):
        gain = lqr_gain(exact, assumed)
        obs = noisy.reset(rng, properties=props, initial_state=[0.0, 0.0, phi0, 0.0])
        while True:
            r = noisy.step([-(gain @ obs)[0]])
            obs = r.obs
            if r.terminated or r.truncated:
                return r.success

    return success_by_design(episode, episodes, seed, start_angle, only)


def main(argv=None):
    args = parse_args(argv)
    t0 = time.perf_counter()
    rows = []
    for a in (float(v) for v in args.start_angles.split(",")):
        for f in (float(v) for v in args.max_forces.split(",")):
            success = run_setting(
                a, f, args.episodes, args.seed, tuple(d for d in args.designs.split(",") if d)
            )
            rows.append({"start_angle_rad": a, "max_force_n": f, "success_rate": success})
            print(
                f"start U[-{a:.3f}, {a:.3f}] rad, {f:.0f} N: "
                + ", ".join(f"{k} {v:.3f}" for k, v in success.items()),
                flush=True,
            )
    out = {
        "episodes": args.episodes,
        "seed": args.seed,
        "settings": rows,
        "wall_s": round(time.perf_counter() - t0, 1),
    }
    if args.json:
        print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
