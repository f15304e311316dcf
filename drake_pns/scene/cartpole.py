"""The CartPole scene: the project's cart-pole model plus per-episode physical properties.
Drake only (never torch).

Model: ``models/cartpole.sdf`` (written for this project; same dynamics as the textbook
cart-pole Drake's examples use, checked to 1e-8 rad over 1 s). A cart (prismatic joint
``CartSlider`` along world x, actuated) carries a pole (revolute joint ``PolePin`` about -y)
modelled as a point mass at ``POLE_LENGTH`` = 0.5 m from the pin; the rod itself is massless.
Default masses: cart 10 kg, pole 1 kg.

Angle convention (the only place it is defined): Drake's joint angle ``theta`` is 0 with the pole
hanging DOWN. The environment uses the angle from UPRIGHT, ``phi = wrap(theta - pi)`` in
(-pi, pi], same rotation sense as the joint (about -y), so ``dphi/dt = dtheta/dt`` and a positive
``phi`` tips the pole's mass towards -x. Use `theta_from_upright` / `upright_from_theta`.

Friction model: MultibodyPlant has no joint Coulomb friction. The paper's "joint friction" is
modelled as *viscous* joint damping, a Context parameter set with ``joint.SetDamping(ctx, d)``:
cart [N s/m] (force -d * xdot) and pole [N m s/rad] (torque -d * thetadot). The discrete solver
treats joint damping implicitly, so large values stay stable.

Time step: ``CARTPOLE_TIME_STEP`` = 1/240 s (4 plant steps per 1/60 s control step, so the held
force never changes mid-step; Isaac Lab's CartPole uses 1/120 s). Chosen by measurement against
a continuous-time reference (RK3, accuracy 1e-10) under 300 steps of a 60 Hz LQR from 0.2 rad:
at the stiffest corner of the property box (pole 10 kg on a 0.1 kg cart, unstable eigenvalue
~44 rad/s) the largest pole-angle error was 2.2e-2 / 1.3e-2 / 6.9e-3 / 2.9e-3 rad at
h = 1/60 / 1/120 / 1/240 / 1/600 s (first order in h; nominal masses: 6e-3 ... 6e-4 rad), all
below the 0.15 rad observation noise; a bare simulator control step cost ~71 / 98 / 118 / 226 us.
1/240 s halves Isaac Lab's discretisation error for ~20 % more time per step.
"""

import math
from dataclasses import dataclass

import numpy as np
from pydrake.multibody.plant import AddMultibodyPlant, MultibodyPlantConfig

from drake_pns.scene.models import CARTPOLE, AddModel, MakeParser

CARTPOLE_TIME_STEP = 1.0 / 240.0  # [s] discrete plant step; 4 per 1/60 s control step
POLE_LENGTH = 0.5  # [m] pin to point mass, from the SDF


@dataclass(frozen=True)
class CartPoleHandles:
    """What the environment needs from the scene."""

    plant: object  # MultibodyPlant
    scene_graph: object  # SceneGraph (visual geometry only; no collision geometry)
    model: object  # ModelInstanceIndex
    cart: object  # RigidBody "Cart"
    pole: object  # RigidBody "Pole" (point mass)
    cart_joint: object  # PrismaticJoint "CartSlider" [m]
    pole_joint: object  # RevoluteJoint "PolePin" [rad], 0 = hanging down


def AddCartPole(builder, *, time_step=CARTPOLE_TIME_STEP):
    """Add a finalized discrete cart-pole plant (and its SceneGraph) to `builder`.

    `time_step` [s] should be 1/(60 k) so that sub-steps tile the 1/60 s control step.
    The actuation input port of the plant is the horizontal force on the cart [N].
    """
    config = MultibodyPlantConfig(
        time_step=time_step,
        discrete_contact_approximation="lagged",  # SAP; TAMSI is deprecated. No contact here.
        use_sampled_output_ports=False,  # ~20 % faster steps; we read state, not sampled ports
    )
    plant, scene_graph = AddMultibodyPlant(config, builder)
    model = AddModel(MakeParser(plant), CARTPOLE)
    plant.Finalize()
    return CartPoleHandles(
        plant=plant,
        scene_graph=scene_graph,
        model=model,
        cart=plant.GetBodyByName("Cart", model),
        pole=plant.GetBodyByName("Pole", model),
        cart_joint=plant.GetJointByName("CartSlider", model),
        pole_joint=plant.GetJointByName("PolePin", model),
    )


def ApplyCartPoleProperties(plant, plant_context, handles, properties):
    """Write one `drake_pns.properties.CARTPOLE` vector into the plant Context.

    `properties` = (cart_friction [N s/m], pole_friction [N m s/rad], cart_mass [kg],
    pole_mass [kg]); the caller checks ranges. Friction is viscous joint damping (see module
    docstring). Call after ``SetDefaultContext``, which restores the SDF defaults (masses 10/1 kg,
    zero damping). `plant` is unused except for symmetry with other scenes' Apply* functions.
    """
    del plant
    cart_friction, pole_friction, cart_mass, pole_mass = (float(v) for v in properties)
    handles.cart_joint.SetDamping(plant_context, cart_friction)
    handles.pole_joint.SetDamping(plant_context, pole_friction)
    handles.cart.SetMass(plant_context, cart_mass)
    handles.pole.SetMass(plant_context, pole_mass)


def upright_from_theta(theta):
    """Drake joint angle (0 = down) [rad] -> angle from upright in (-pi, pi] [rad]."""
    return math.pi - ((math.pi - (theta - math.pi)) % (2.0 * math.pi))


def theta_from_upright(phi):
    """Angle from upright [rad] -> Drake joint angle (0 = down) [rad]."""
    return phi + math.pi


def SetCartPoleState(plant, plant_context, handles, x, xdot, phi, phidot):
    """Set the state: cart x [m], xdot [m/s], pole angle from upright phi [rad], phidot [rad/s]."""
    handles.cart_joint.set_translation(plant_context, x)
    handles.cart_joint.set_translation_rate(plant_context, xdot)
    handles.pole_joint.set_angle(plant_context, theta_from_upright(phi))
    handles.pole_joint.set_angular_rate(plant_context, phidot)


def GetCartPoleState(plant, plant_context, handles):
    """State as np.array([x [m], xdot [m/s], phi from upright [rad], phidot [rad/s]])."""
    x = handles.cart_joint.get_translation(plant_context)
    xdot = handles.cart_joint.get_translation_rate(plant_context)
    theta = handles.pole_joint.get_angle(plant_context)
    thetadot = handles.pole_joint.get_angular_rate(plant_context)
    return np.array([x, xdot, upright_from_theta(theta), thetadot])
