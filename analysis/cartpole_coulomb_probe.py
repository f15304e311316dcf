"""Would CartPole need its properties if its cart friction were Coulomb, as in PhysX?

The paper's CartPole runs in Isaac Lab, whose joint friction is PhysX's: a unitless coefficient
bounding the friction by the force the joint transmits (for the cart, its and the pole's
weight on the rail): Coulomb friction. Ours (drake_pns.scene.cartpole) is viscous joint damping,
because MultibodyPlant has no joint Coulomb friction. This probe builds the cart the other way,
riding on its rail by contact (models/cartpole_rail.sdf: friction = coefficient x the rail's
normal force, SAP at the environment's 1/240 s), and asks two things:

1. ``stiction``: does the coefficient mean what it says? A cart with the pole hanging is pushed
   for 1 s with a force of a fraction of mu (M + m) g; below 1 it must stay put, above it must
   accelerate at (F - mu (M + m) g) / (M + m).
2. ``designs``: the LQR of drake_pns.envs.cartpole_lqr (designed without the rail friction) plus
   a Coulomb feed-forward mu (M + m) g sign(u) (``--compensation sign``; ``none`` without), for
   the designs of analysis/cartpole_lqr_probe.py (true, nominal, each property at the far end
   of its range from the truth), the paper's start, noise, 100 N and 5 s, the same objects for
   every design. The pole's friction stays viscous (the pin's Coulomb friction has no
   MultibodyPlant counterpart either).

    python analysis/cartpole_coulomb_probe.py --episodes 60 --compensation sign,none --json
"""

import argparse
import json
import math
import sys
import time

import numpy as np

RAIL_Z = -0.07  # [m] the rail's top: the cart's shoes rest on it (models/cartpole_rail.sdf)
SHOE_FRICTION = 1.0  # the shoes' coefficient in the model file


def parse_args(argv):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=60, help="episodes per design")
    ap.add_argument("--seed", type=int, default=20261221)
    ap.add_argument("--compensation", default="sign,none", help="comma list: sign, none")
    ap.add_argument("--designs", default="", help="comma list of designs to run (default: all)")
    ap.add_argument("--json", action="store_true", help="print one JSON line at the end")
    return ap.parse_args(argv)


class RailCartPole:
    """The rail cart-pole in one Simulator: reset(properties, state), step(force) -> state
    (x [m], xdot [m/s], phi from upright [rad], phidot [rad/s])."""

    def __init__(self):
        from pydrake.geometry import AddContactMaterial, HalfSpace, ProximityProperties
        from pydrake.math import RigidTransform
        from pydrake.multibody.plant import AddMultibodyPlant, CoulombFriction, MultibodyPlantConfig
        from pydrake.systems.analysis import Simulator
        from pydrake.systems.framework import DiagramBuilder

        from drake_pns.scene.cartpole import CARTPOLE_TIME_STEP
        from drake_pns.scene.models import AddModel, MakeParser

        self.h = CARTPOLE_TIME_STEP
        builder = DiagramBuilder()
        config = MultibodyPlantConfig(time_step=self.h, discrete_contact_approximation="lagged")
        plant, self.scene_graph = AddMultibodyPlant(config, builder)
        AddModel(MakeParser(plant), "cartpole_rail.sdf")
        props = ProximityProperties()
        AddContactMaterial(20.0, 1e5, CoulombFriction(1.0, 1.0), props)
        self.rail = plant.RegisterCollisionGeometry(
            plant.world_body(), RigidTransform([0.0, 0.0, RAIL_Z]), HalfSpace(), "rail", props
        )
        plant.Finalize()
        self.plant, self.diagram = plant, builder.Build()
        self.simulator = Simulator(self.diagram)
        self.context = self.simulator.get_mutable_context()
        self.plant_context = plant.GetMyMutableContextFromRoot(self.context)
        self.sg_context = self.scene_graph.GetMyMutableContextFromRoot(self.context)
        self.cart, self.pole = plant.GetBodyByName("Cart"), plant.GetBodyByName("Pole")
        self.slider, self.lift = plant.GetJointByName("CartSlider"), plant.GetJointByName("CartLift")
        self.pin = plant.GetJointByName("PolePin")

    def reset(self, properties, state):
        from drake_pns.scene.apply import FRICTION, _update_geometry, friction, partner_friction

        mu, pole_damping, cart_mass, pole_mass = (float(v) for v in properties)
        ctx = self.plant_context
        self.diagram.SetDefaultContext(self.context)
        self.cart.SetMass(ctx, cart_mass)
        self.pole.SetMass(ctx, pole_mass)
        self.pin.SetDamping(ctx, pole_damping)
        rail_mu = partner_friction(mu, SHOE_FRICTION)
        _update_geometry(
            self.scene_graph, self.sg_context, self.plant, self.rail, {FRICTION: friction(rail_mu, rail_mu)}
        )
        x, xdot, phi, phidot = (float(v) for v in state)
        self.slider.set_translation(ctx, x)
        self.slider.set_translation_rate(ctx, xdot)
        self.lift.set_translation(ctx, -(cart_mass + pole_mass) * 9.81 / 2e5)  # two shoes, 1e5 N/m
        self.pin.set_angle(ctx, phi + math.pi)
        self.pin.set_angular_rate(ctx, phidot)
        self.force = self.plant.get_actuation_input_port().FixValue(ctx, [0.0])
        self.context.SetTime(0.0)
        self.simulator.Initialize()
        self.steps = 0

    def state(self):
        from drake_pns.scene.cartpole import upright_from_theta

        ctx = self.plant_context
        return np.array(
            [
                self.slider.get_translation(ctx),
                self.slider.get_translation_rate(ctx),
                upright_from_theta(self.pin.get_angle(ctx)),
                self.pin.get_angular_rate(ctx),
            ]
        )

    def step(self, force, control_dt=1.0 / 60.0):
        """Hold `force` [N] for one control step (to the middle of its last plant step)."""
        self.force.GetMutableData().get_mutable_value().SetAtIndex(0, float(force))
        self.steps += 1
        self.simulator.AdvanceTo(self.steps * control_dt - 0.5 * self.h)
        return self.state()


def stiction(
    env, cases=((0.5, 2.0, 1.0), (0.2, 8.0, 3.0), (1.0, 0.5, 0.5)), fractions=(0.5, 0.9, 1.1, 1.5, 2.0)
):
    """Rows (mu, cart_mass, pole_mass, fraction, travel over 1 s [m], expected [m]): a push of
    fraction x mu (M + m) g held 60 control steps, the pole hanging (a rigid load)."""
    rows = []
    for mu, cart_mass, pole_mass in cases:
        total = cart_mass + pole_mass
        for fraction in fractions:
            env.reset((mu, 0.0, cart_mass, pole_mass), (0.0, 0.0, math.pi, 0.0))
            for _ in range(60):
                s = env.step(fraction * mu * total * 9.81)
            t = env.steps / 60.0 - 0.5 * env.h
            accel = max(0.0, (fraction - 1.0) * mu * 9.81)
            rows.append((mu, cart_mass, pole_mass, fraction, float(s[0]), 0.5 * accel * t * t))
    return rows


def run_designs(env, episodes, seed, compensation, only=()):
    from cartpole_lqr_probe import success_by_design

    from drake_pns.envs.cartpole import (
        HORIZON_STEPS,
        INITIAL_ANGLE,
        MAX_FORCE,
        OBS_EPISODE_SIGMA,
        OBS_STEP_SIGMA,
        POLE_LIMIT,
        TRACK_LIMIT,
    )
    from drake_pns.envs.cartpole_lqr import lqr_gain

    def episode(rng, props, q, phi0):
        offset = rng.normal(0.0, OBS_EPISODE_SIGMA)
        gain = lqr_gain((0.0, q[1], q[2], q[3]))  # the rail's friction is not in the linear model
        coulomb = q[0] * (q[2] + q[3]) * 9.81 if compensation == "sign" else 0.0
        env.reset(props, (0.0, 0.0, phi0, 0.0))
        s = env.state()
        for _ in range(HORIZON_STEPS):
            obs = s + offset + rng.normal(0.0, OBS_STEP_SIGMA)
            u = -(gain @ obs)[0] * MAX_FORCE
            if abs(u) > 1.0:
                u += math.copysign(coulomb, u)
            s = env.step(min(max(u, -MAX_FORCE), MAX_FORCE))
            if abs(s[2]) > POLE_LIMIT or abs(s[0]) > TRACK_LIMIT:
                return False
        return True

    return success_by_design(episode, episodes, seed, INITIAL_ANGLE, only)


def main(argv=None):
    args = parse_args(argv)
    t0 = time.perf_counter()
    env = RailCartPole()
    rows = stiction(env)
    for mu, cm, pm, fr, got, want in rows:
        print(
            f"stiction mu {mu} cart {cm} kg pole {pm} kg, push {fr} mu (M+m) g: {got:.4f} m in 1 s (expected {want:.4f})"
        )
    out = {
        "stiction": [
            dict(zip(("mu", "cart_mass_kg", "pole_mass_kg", "push_fraction", "travel_m", "expected_m"), r))
            for r in rows
        ]
    }
    only = tuple(d for d in args.designs.split(",") if d)
    out["success_rate"] = {}
    for comp in (c for c in args.compensation.split(",") if c):
        if comp not in ("sign", "none"):
            raise SystemExit(f"cartpole_coulomb_probe: unknown compensation {comp!r}; use sign or none")
        success = run_designs(env, args.episodes, args.seed, comp, only)
        out["success_rate"][comp] = success
        print(f"compensation {comp}: " + ", ".join(f"{k} {v:.3f}" for k, v in success.items()), flush=True)
    out |= {"episodes": args.episodes, "seed": args.seed, "wall_s": round(time.perf_counter() - t0, 1)}
    if args.json:
        print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
