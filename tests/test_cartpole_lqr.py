"""The model-based CartPole controller (drake_pns.envs.cartpole_lqr): its model is the Drake
environment's, it balances, and it plugs into the sweep's policy interface."""

import numpy as np
import pytest
import torch

from drake_pns.envs.cartpole import CartPoleEnv
from drake_pns.envs.cartpole_lqr import CartPoleLQR, control_step_map, discrete_dynamics
from drake_pns.properties import CARTPOLE
from drake_pns.training.sensitivity_stage import ControllerPolicy


@pytest.mark.parametrize("props", [(0.5, 0.5, 5.05, 5.05), (0.0, 0.0, 0.1, 10.0), (0.2, 0.9, 0.3, 2.0)])
def test_linear_model_is_the_drake_environments_control_step(props):
    env = CartPoleEnv(observation_noise=False)
    a, b = control_step_map(env, np.array(props))
    ad, bd = discrete_dynamics(props)
    # Drake's 1/240 s discrete steps against an exact zero-order hold: a few per cent at most.
    assert np.abs(a - ad).max() <= 0.05 * np.abs(a).max()
    assert np.abs(b - bd).max() <= 0.05 * np.abs(b).max()


def test_lqr_balances_the_pole_and_centres_the_cart():
    env = CartPoleEnv(observation_noise=False)
    props = np.array([0.3, 0.1, 2.0, 1.0])
    lqr = CartPoleLQR()
    obs = env.reset(np.random.default_rng(1), properties=props, initial_state=[0.0, 0.0, 0.25, 0.0])
    for _ in range(env.horizon_steps):
        r = env.step(lqr.actions(obs, props)[0])
        obs = r.obs
        if r.terminated or r.truncated:
            break
    assert r.success
    assert abs(obs[2]) < 1e-3 and abs(obs[0]) < 0.05  # upright, cart back near x = 0 [m]


def test_a_far_wrong_cart_mass_changes_the_action():
    lqr = CartPoleLQR()
    obs = np.array([[0.0, 0.0, 0.05, 0.0]])
    light, heavy = lqr.actions(obs, [[0.5, 0.5, 0.1, 1.0]]), lqr.actions(obs, [[0.5, 0.5, 10.0, 1.0]])
    assert light[0, 0] != pytest.approx(heavy[0, 0], rel=0.5)
    assert np.all(np.abs(heavy) <= 1.0)


def test_controller_policy_reads_newest_observation_and_physical_properties():
    seen = {}

    class Recorder:
        def actions(self, obs, properties):
            seen["obs"], seen["props"] = obs, properties
            return np.zeros((len(obs), 1))

    policy = ControllerPolicy(Recorder(), "cartpole")
    stack = torch.arange(2 * 5 * 4, dtype=torch.float32).reshape(2, 5, 4)  # newest first
    props = torch.tensor(CARTPOLE.normalize(np.array([[0.0, 1.0, 0.1, 10.0], [0.5, 0.5, 5.05, 5.05]])))
    action, extra = policy.act(stack, props.float(), goal=torch.zeros(2, 0))
    assert action.shape == (2, 1) and extra is None and not policy.recurrent
    np.testing.assert_allclose(seen["obs"], stack[:, 0].numpy())
    np.testing.assert_allclose(seen["props"], [[0.0, 1.0, 0.1, 10.0], [0.5, 0.5, 5.05, 5.05]], atol=1e-5)
