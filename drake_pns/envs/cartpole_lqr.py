"""A privileged model-based CartPole controller: discrete-time LQR on the linearised cart-pole,
designed from the properties it is given. numpy and scipy only.

Why it exists: under the paper's CartPole setup (start U[-0.25, 0.25] rad, 100 N, 5 s, pi/2
tolerance, the paper's noise) a PPO task policy ignores its property inputs (held-out 0.963 with
every input replaced, models/checkpoints/cartpole/report.json), because a controller that knows
nothing balances as well as one that knows everything: this LQR designed at mid-range
properties lands as often as with the true ones (`analysis/cartpole_lqr_probe.py`). A
controller that does use the properties is what the sensitivity analysis can read per property;
this is that controller (docs/DESIGN.md, "CartPole").

Model (angle convention of `drake_pns.scene.cartpole`: phi from upright, positive tips the
point mass towards -x): cart mass M, point-mass pole m at l = POLE_LENGTH, viscous cart damping
c [N s/m] and pin damping b [N m s/rad]. Linearised at the upright,

    M xddot = F - c xdot + m g phi - (b / l) phidot
    phiddot = xddot / l + (g / l) phi - b / (m l^2) phidot

discretised with a zero-order hold over the 1/60 s control step (the environment holds its
force for the whole step). The gain acts on the normalised action (force / max_force) and the
action is clipped to [-1, 1] as the environment clips it.
"""

import numpy as np
import scipy.linalg

from drake_pns.layout import GRAVITY
from drake_pns.scene.cartpole import POLE_LENGTH

CONTROL_DT = 1.0 / 60.0  # [s], the environment's control step
MAX_FORCE = 100.0  # [N] at action 1, the environment's
STATE_WEIGHTS = (1.0, 1.0, 10.0, 1.0)
"""LQR Q diagonal on (x [m], xdot [m/s], phi [rad], phidot [rad/s])."""
ACTION_WEIGHT = 1.0
"""LQR R on the normalised action."""


def linearized_dynamics(properties, pole_length=POLE_LENGTH, gravity=GRAVITY):
    """Continuous-time (A (4, 4), B (4, 1) per newton) at the upright for one CARTPOLE vector
    (cart_friction, pole_friction, cart_mass, pole_mass) in physical units."""
    c, b, M, m = (float(v) for v in properties)
    length, g = float(pole_length), float(gravity)
    xdd = np.array([0.0, -c / M, m * g / M, -b / (M * length)])
    phidd = xdd / length + np.array([0.0, 0.0, g / length, -b / (m * length * length)])
    A = np.array([[0.0, 1.0, 0.0, 0.0], xdd, [0.0, 0.0, 0.0, 1.0], phidd])
    B = np.array([[0.0], [1.0 / M], [0.0], [1.0 / (M * length)]])
    return A, B


def discrete_dynamics(properties, dt=CONTROL_DT, max_force=MAX_FORCE):
    """Zero-order-hold (Ad, Bd) of one control step, Bd per unit of normalised action."""
    A, B = linearized_dynamics(properties)
    n = A.shape[0]
    block = np.zeros((n + 1, n + 1))
    block[:n, :n], block[:n, n:] = A, B * float(max_force)
    e = scipy.linalg.expm(block * float(dt))
    return e[:n, :n], e[:n, n:]


def control_step_map(env, properties, eps=1e-4):
    """(Ad, Bd) of a CartPoleEnv's own control step at the upright for `properties`, by central
    differences of its true state (build `env` with observation_noise=False); Bd per unit of
    normalised action. What `discrete_dynamics` models, measured on the Drake plant."""
    rng = np.random.default_rng(0)

    def f(x, u):
        env.reset(rng, properties=properties, initial_state=x)
        return env.step([u]).info["state"]

    x0 = np.zeros(4)
    a = np.stack([(f(x0 + eps * e, 0.0) - f(x0 - eps * e, 0.0)) / (2 * eps) for e in np.eye(4)], axis=1)
    b = ((f(x0, eps) - f(x0, -eps)) / (2 * eps)).reshape(4, 1)
    return a, b


def gain_of_map(Ad, Bd, q=STATE_WEIGHTS, r=ACTION_WEIGHT):
    """K (1, 4) of the discrete LQR on the one-step map (Ad, Bd): action = -K state."""
    Q, R = np.diag(np.asarray(q, float)), np.array([[float(r)]])
    P = scipy.linalg.solve_discrete_are(Ad, Bd, Q, R)
    return np.linalg.solve(R + Bd.T @ P @ Bd, Bd.T @ P @ Ad)


def lqr_gain(properties, dt=CONTROL_DT, max_force=MAX_FORCE, q=STATE_WEIGHTS, r=ACTION_WEIGHT):
    """K (1, 4): action = -K state is the discrete LQR of the linearised cart-pole."""
    return gain_of_map(*discrete_dynamics(properties, dt, max_force), q, r)


class CartPoleLQR:
    """The controller over a batch: actions(obs (N, 4), properties (N, 4) physical) -> (N, 1) in
    [-1, 1]. Gains are cached per property vector (an episode keeps its properties)."""

    def __init__(self, max_force=MAX_FORCE, q=STATE_WEIGHTS, r=ACTION_WEIGHT):
        self.max_force, self.q, self.r = float(max_force), tuple(q), float(r)
        self._gains = {}

    def gain(self, properties):
        key = tuple(np.round(np.asarray(properties, float), 9))
        if key not in self._gains:
            if len(self._gains) > 100_000:
                self._gains.clear()
            self._gains[key] = lqr_gain(key, max_force=self.max_force, q=self.q, r=self.r)
        return self._gains[key]

    def actions(self, obs, properties):
        obs, properties = np.atleast_2d(obs), np.atleast_2d(properties)
        u = np.array([-(self.gain(p) @ o)[0] for o, p in zip(obs, properties)])
        return np.clip(u, -1.0, 1.0).reshape(-1, 1)
