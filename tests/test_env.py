"""The single-environment contract: shapes, seeding, noise statistics, termination, success."""

from dataclasses import replace

import numpy as np
import pytest

from drake_pns import layout
from drake_pns.config import EnvConfig
from drake_pns.envs import task_rules
from drake_pns.envs.drake_env import ManipulationEnv
from drake_pns.envs.observation import EPISODE_SIGMA, OBS_DIM, STEP_SIGMA
from drake_pns.properties import STRIKING, PropertyError


@pytest.fixture(scope="module")
def env():
    return ManipulationEnv(EnvConfig(task="striking"))


def test_shapes_and_seeding(env):
    obs_a = [env.reset(np.random.default_rng(5))] + [env.step(np.array([0.3, 0.0])).obs for _ in range(10)]
    props_a = env.properties
    obs_b = [env.reset(np.random.default_rng(5))] + [env.step(np.array([0.3, 0.0])).obs for _ in range(10)]
    assert obs_a[0].shape == (OBS_DIM,)
    np.testing.assert_array_equal(np.array(obs_a), np.array(obs_b))
    np.testing.assert_array_equal(props_a, env.properties)
    assert not np.array_equal(env.reset(np.random.default_rng(6)), obs_a[0])


def test_noise_statistics(env):
    rng = np.random.default_rng(0)
    within, first = [], []
    for _ in range(300):
        first.append(env.reset(rng, properties=STRIKING.nominal()))
    first = np.array(first)
    # across episodes: step and episodic noise add up
    np.testing.assert_allclose(first.std(axis=0), np.hypot(STEP_SIGMA, EPISODE_SIGMA), rtol=0.15)
    env.reset(rng, properties=STRIKING.nominal())
    within = np.array([env.observe() for _ in range(400)])
    # within an episode only the step-wise noise varies (object and pusher at rest)
    np.testing.assert_allclose(within.std(axis=0), STEP_SIGMA, rtol=0.15)


def test_pusher_leaving_workspace_fails_with_penalty(env):
    env.reset(np.random.default_rng(1), properties=STRIKING.nominal())
    for _ in range(100):
        r = env.step(np.array([-1.0, 0.0]))  # straight back, out of the workspace
        if r.terminated:
            break
    assert r.terminated and r.failure and not r.success
    assert r.reward == task_rules.FAILURE_REWARD


def test_puck_resting_in_target_is_a_success(env):
    L = layout.STRIKING
    env.reset(
        np.random.default_rng(2),
        properties=STRIKING.nominal(),
        initial_state=((L.target_center[0], L.target_center[1], 0.0), L.pusher_start),
    )
    r = env.step(np.zeros(2))
    assert r.terminated and r.success and r.reward == task_rules.SUCCESS_REWARD


def test_horizon_truncates():
    env = ManipulationEnv(EnvConfig(task="striking", horizon_steps=3))
    env.reset(np.random.default_rng(0), properties=STRIKING.nominal())
    results = [env.step(np.zeros(2)) for _ in range(3)]
    assert [r.truncated for r in results] == [False, False, True]
    assert not any(r.terminated for r in results)


def test_edge_box_sliding_off_the_table_fails():
    from drake_pns.properties import EDGE_PUSHING

    env = ManipulationEnv(EnvConfig(task="edge_pushing", observation_noise=False))
    L = layout.EDGE_PUSHING
    slippery = EDGE_PUSHING.nominal()
    slippery[:2] = 0.05  # static and dynamic friction
    env.reset(np.random.default_rng(0), properties=slippery, initial_state=((0.585, 0.0, 0.0), (0.515, 0.0)))
    for k in range(120):  # a 1-step shove towards the far edge, then back off: the box slides on
        r = env.step(np.array([1.0, 0.0]) if k < 1 else np.array([-1.0, 0.0]))
        if r.terminated:
            break
    assert r.failure and r.reward == task_rules.FAILURE_REWARD
    # the box's centre left the table; the pusher, backing off, is inside its workspace (it
    # cannot pass x = 0.55 m), so the box alone ended the episode
    assert env.sim.object_pose()[0] > 0.5 * layout.TABLE_SIZE[0]
    assert L.pusher_workspace.contains(*env.sim.pusher_xy())


def test_bad_property_is_rejected_before_simulation(env):
    p = STRIKING.nominal()
    p[STRIKING.index("dynamic_friction")] = 0.9
    with pytest.raises(PropertyError, match="dynamic_friction=0.9"):
        env.reset(np.random.default_rng(0), properties=p)


def test_divergence_ends_the_episode_as_a_failure(env, monkeypatch, caplog):
    from drake_pns.scene.sim import SimulationDiverged

    env.reset(np.random.default_rng(0), properties=STRIKING.nominal())

    def boom(dt):
        raise SimulationDiverged("non-finite state")

    monkeypatch.setattr(env.sim, "advance", boom)
    r = env.step(np.zeros(2))
    assert r.terminated and r.failure and r.diverged
    assert "diverged" in caplog.text


def test_progress_bonus_pays_only_for_distance_gained():
    from drake_pns.envs.task_rules import progress_bonus

    target, start = (0.72, 0.0), (0.35, 0.0)
    assert progress_bonus(40.0, target, start, start) == 0.0  # standing still earns nothing
    assert abs(progress_bonus(40.0, target, start, (0.62, 0.0)) - 40.0 * 0.27) < 1e-12
    assert progress_bonus(40.0, target, start, (0.2, 0.0)) == 0.0  # moved away: no penalty either


def test_dense_progress_sums_to_the_distance_gained_over_the_episode():
    # Two identical episodes (same seed and actions), with and without the dense term: the
    # difference of their reward sums is 40 x (d_start - d_now), whatever the path.
    plain = ManipulationEnv(EnvConfig(task="striking"))
    dense = ManipulationEnv(EnvConfig(task="striking", dense_progress=40.0))
    sums = []
    for e in (plain, dense):
        e.reset(np.random.default_rng(3))
        total = 0.0
        for k in range(14):  # push the puck forward, then back off
            r = e.step(np.array([0.6, 0.0]) if k < 8 else np.array([-0.5, 0.0]))
            total += r.reward
            assert not r.terminated
        sums.append(total)
    target = np.array(layout.STRIKING.target_center)
    d0 = np.hypot(*(np.array(layout.STRIKING.object_start) - target))
    d1 = np.hypot(*(dense.sim.object_pose()[:2] - target))
    assert d0 - d1 > 0.05  # the puck really moved towards the target
    assert sums[1] - sums[0] == pytest.approx(40.0 * (d0 - d1), abs=1e-9)
    moved_away = task_rules.dense_progress(40.0, target, (0.3, 0.0), (0.2, 0.0))
    assert moved_away == pytest.approx(-40.0 * 0.10)  # 0.05 m -> 0.15 m from the target: moving away costs


def test_stall_truncation_cuts_a_resting_puck_after_it_moved_only():
    cfg = EnvConfig(task="striking", stall_truncate_steps=10)
    env = ManipulationEnv(cfg)
    env.reset(np.random.default_rng(2), properties=STRIKING.nominal())
    for _ in range(30):  # the puck has not moved yet: waiting never truncates
        r = env.step(np.zeros(2))
        assert not r.truncated and not r.terminated
    steps = 0
    while True:  # a gentle push, then back off; the puck comes to rest within reach
        steps += 1
        r = env.step(np.array([0.3, 0.0]) if steps <= 12 else np.array([-0.3, 0.0]))
        if r.terminated or r.truncated:
            break
        assert steps < 200
    assert r.truncated and not r.terminated and not r.success and not r.failure
    assert env.sim.object_pose()[0] < layout.STRIKING.pusher_workspace.x_max + 0.05  # within reach
    off = ManipulationEnv(EnvConfig(task="striking"))  # the default (evaluation): the full horizon
    off.reset(np.random.default_rng(2), properties=STRIKING.nominal())
    for k in range(30 + steps + 10):
        r = off.step(np.zeros(2) if k < 30 else (np.array([0.3, 0.0]) if k < 42 else np.array([-0.3, 0.0])))
        assert not r.truncated and not r.terminated


def test_free_slide_pays_for_sliding_clear_of_the_pusher_only():
    reach = layout.PUCK_RADIUS + layout.PUSHER_RADIUS
    assert task_rules.free_slide("striking", (0.0, 0.0), 0.05, (-(reach + 0.02), 0.0)) == pytest.approx(0.5)
    assert task_rules.free_slide("striking", (0.0, 0.0), 0.3, (-(reach + 0.02), 0.0)) == 1.0  # clipped
    assert task_rules.free_slide("striking", (0.0, 0.0), 0.3, (-reach, 0.0)) == 0.0  # carried by the pusher
    # a box is touched up to its half diagonal away
    assert task_rules.free_slide("edge_pushing", (0.4, 0.0), 0.3, (0.4 - 0.075, 0.0)) == 0.0
    assert task_rules.free_slide("edge_pushing", (0.4, 0.0), 0.3, (0.4 - 0.095, 0.0)) == 1.0


def test_exploration_step_reward_is_the_true_state_slide_signal():
    # In exploration mode the environment's reward is free_slide of the true state: 0 at rest
    # whatever the observation noise, positive once a strike sends the puck off the pusher.
    env = ManipulationEnv(
        EnvConfig(task="striking", mode="exploration", horizon_steps=60, exploration_max_displacement=0.5)
    )
    env.reset(np.random.default_rng(4), properties=STRIKING.nominal())
    rewards = [env.step(np.zeros(2)).reward for _ in range(5)]
    assert rewards == [0.0] * 5
    for k in range(40):
        r = env.step(np.array([0.5, 0.0]) if k < 6 else (np.array([-0.5, 0.0]) if k < 14 else np.zeros(2)))
        rewards.append(r.reward)
        if r.terminated:
            break
    assert max(rewards) > 0.3 and not r.failure


def _probe_from_rest(env, rng, properties, steps):
    """A plain start with `properties`, then the canonical probe for `steps` steps -> object pose."""
    from drake_pns.envs.observation import true_observation
    from drake_pns.envs.scripted import ProbePolicy

    env.reset(rng, properties=properties)
    probe = ProbePolicy("striking", 1, env.control_dt)
    probe.resample(rng, true_observation(env.sim.object_pose(), env.sim.pusher_xy())[None], np.array([True]))
    for _ in range(steps):
        env.apply_action(probe()[0])
        env.sim.advance(env.control_dt)
    return env.sim.object_pose()


def test_exploration_starts_begin_where_the_probe_leaves_the_object():
    # the free puck at Striking's 1/168 s (its restitution map covers the sampled [0, 0.16])
    base = EnvConfig(task="striking", object_joint="free", time_step=1.0 / 168.0, observation_noise=False)
    env = ManipulationEnv(replace(base, exploration_start_probability=1.0, exploration_start_max_s=1.0))
    plain = ManipulationEnv(base)
    rng = np.random.default_rng(4)
    seen = []
    for _ in range(6):
        env.reset(rng)
        k = env.exploration_start_steps
        assert 0 <= k <= 24 and env.steps == 0
        pose, vel = env.sim.object_pose(), env.sim.object_velocity()
        seen.append((k, np.hypot(*pose[:2] - np.array(layout.STRIKING.object_start)), np.hypot(*vel[:2])))
        # the same object probed from rest for k steps is where the episode starts
        np.testing.assert_allclose(
            _probe_from_rest(plain, np.random.default_rng(0), env.properties, k), pose, atol=1e-9
        )
    assert len({k for k, _, _ in seen}) > 2  # drawn, not fixed
    assert any(d > 0.005 for _, d, _ in seen)  # some starts moved by the probe
    assert any(v > 0.01 for _, _, v in seen)  # and some still moving
    plain.reset(rng)
    assert plain.exploration_start_steps == 0 and np.hypot(*plain.sim.object_velocity()[:2]) == 0.0


def test_exploration_starts_need_one_plant_per_environment():
    from drake_pns.config import ConfigError, VecEnvConfig, check_plant_copies
    from drake_pns.envs.vec_env import VecEnv
    from drake_pns.training.pipeline import PipelineConfig

    env = EnvConfig(task="striking", exploration_start_probability=0.5)
    with pytest.raises(ConfigError, match="one plant per environment"):
        VecEnv(VecEnvConfig(env=env))  # planar: 4 copies per plant by default
    check_plant_copies(VecEnvConfig(env=env, envs_per_plant=1))
    check_plant_copies(VecEnvConfig(env=replace(env, object_joint="free")))
    # a pipeline config is checked once its physics is in the stages: free (both presets) passes,
    # planar does not
    preset = PipelineConfig.for_task("striking")

    def starts(p):
        tp = preset.task_policy
        return replace(tp, vec=replace(tp.vec, env=replace(tp.vec.env, exploration_start_probability=p)))

    for physics, ok in (("free", True), ("planar", False)):
        feet = preset.physics.object_feet if physics == "free" else "rings"  # planar objects have rings only
        cfg = replace(
            preset,
            task_policy=starts(0.0),
            physics=replace(preset.physics, object_joint=physics, object_feet=feet),
        )
        if ok:
            replace(cfg, task_policy=starts(0.5))
        else:
            with pytest.raises(ConfigError, match="task_policy.vec: .*one plant per environment"):
                replace(cfg, task_policy=starts(0.5))
    with pytest.raises(ConfigError, match="exploration_start_probability must lie in"):
        EnvConfig(exploration_start_probability=1.5)
