"""The task policy's expert warm start: the slide-model fit on a synthetic case with a known
answer, the expert's line-up / strike / stop on a hand case, what a calibrated strike does to the
puck in the training scene, behaviour cloning, and that a resumed stage does not redo it."""

import json
import math
from dataclasses import replace

import numpy as np
import pytest
import torch

from drake_pns import layout
from drake_pns.bundle import make_task_policy
from drake_pns.config import EnvConfig, VecEnvConfig
from drake_pns.envs.expert import (
    CONTACT,
    SETTLE_STEPS,
    STOP,
    STRIKE,
    STRIKE_GAP,
    STRIKE_STOP_X,
    EdgePushExpert,
    SlideModel,
    StrikeExpert,
    calibrate_slide_model,
    final_speed,
    fit_slide_model,
    room_speed,
    slide_features,
    stopping_distance,
)
from drake_pns.learning.checkpoints import load_checkpoint
from drake_pns.learning.imitation import clone_task_actor
from drake_pns.learning.ppo import PPOConfig
from drake_pns.properties import property_set
from drake_pns.training.task_policy import TaskPolicyConfig, train_task_policy

STRIKING = property_set("striking")


def test_fit_slide_model_recovers_a_known_model():
    rng = np.random.default_rng(0)
    n = 400
    s = {
        "mu": rng.uniform(0.05, 0.3, n),
        "e": rng.uniform(0, 0.08, n),
        "mass": rng.uniform(0.02, 0.5, n),
        "com_along": rng.uniform(-0.028, 0.028, n),
        "com_across": rng.uniform(-0.028, 0.028, n),
        "v": rng.uniform(0.3, 1.2, n),
        "carry": rng.uniform(0.01, 0.2, n),
    }
    true_k = np.array([0.6, 0.5, 0.0, 0.0, 1.0, -5.0, 0.0, 0.1, 0.2, 0.0])
    k = (
        slide_features(s["mu"], s["e"], s["mass"], s["com_along"], s["com_across"], s["v"], s["carry"])
        @ true_k
    )
    s["slide"] = k * s["v"] ** 2 / (2 * s["mu"] * layout.GRAVITY)  # d = k v^2 / (2 mu g)
    s["lateral"] = 2.0 * s["com_across"] + 3.0 * s["com_across"] * s["slide"]
    model, fit = fit_slide_model(s)
    assert np.allclose(model.k_coef, true_k, atol=1e-6)
    assert np.allclose(model.drift, (2.0, 3.0), atol=1e-6)
    assert fit["k_residual_sd"] < 1e-6 and fit["samples"] == n
    assert SlideModel.from_dict(model.to_dict()) == model
    with pytest.raises(ValueError, match="features"):
        SlideModel.from_dict({**model.to_dict(), "features": ["1"]})


def test_expert_lines_up_strikes_at_the_model_speed_and_stops():
    model = SlideModel()  # k = 0.7 everywhere, no drift
    expert = StrikeExpert(1, model)
    props = STRIKING.nominal().copy()  # CoM centred
    props[STRIKING.index("dynamic_friction")] = 0.1
    goal = np.array([[0.35, 0.0]])
    lineup_x = -(CONTACT + STRIKE_GAP)
    # far from the line-up point: P-control towards it, capped at the approach speed
    a = expert(np.array([[0.0, 0.0, 0.0, -0.2, 0.0]]), props[None], goal)[0]
    assert a[0] > 0 and abs(a[1]) < 1e-12 and expert.phase[0] == 0
    assert math.isclose(np.linalg.norm(a) * 1.2, 0.6)
    # at the line-up point: it waits there SETTLE_STEPS steps, then strikes along +x at
    # sqrt(2 mu g d / k), d from release to the goal
    for _ in range(SETTLE_STEPS - 1):
        a = expert(np.array([[0.0, 0.0, 0.0, lineup_x, 0.0]]), props[None], goal)[0]
        assert expert.phase[0] == 0 and np.linalg.norm(a) < 1e-9
    a = expert(np.array([[0.0, 0.0, 0.0, lineup_x, 0.0]]), props[None], goal)[0]
    release_x = STRIKE_STOP_X + CONTACT
    v = math.sqrt(2 * 0.1 * layout.GRAVITY * (0.35 - release_x) / 0.7)
    assert (
        v < 1.2
        and expert.phase[0] == STRIKE
        and math.isclose(a[0] * 1.2, v, rel_tol=1e-9)
        and abs(a[1]) < 1e-12
    )
    assert math.isclose(expert.record[0]["carry"], STRIKE_STOP_X - lineup_x - STRIKE_GAP)
    # a pusher that tracks its command: full-speed steps while the next step and the stopping
    # distance fit before STRIKE_STOP_X, one slower last step, then still
    x, dt, commands = lineup_x, 1.0 / 24.0, []
    while expert.phase[0] == STRIKE:
        x += a[0] * 1.2 * dt
        commands.append(a[0] * 1.2)
        a = expert(np.array([[0.0, 0.0, 0.0, x, 0.0]]), props[None], goal)[0]
    commands.append(a[0] * 1.2)
    assert expert.phase[0] == STOP and all(math.isclose(c, v) for c in commands[:-1])
    assert 0.0 < commands[-1] < v
    # the expert's model of the last step: the speed moves from v to the command, then stops
    x_rest = x + (v + commands[-1]) / 2 * dt + stopping_distance(commands[-1])
    assert abs(x_rest - STRIKE_STOP_X) < 1e-6  # the last command uses the room exactly
    a = expert(np.array([[0.0, 0.0, 0.0, x, 0.0]]), props[None], goal)[0]
    assert np.all(a == 0)
    expert.reset()
    assert expert.phase[0] == 0 and expert.record[0] == {}


def test_expert_strike_speed_leaves_room_to_stop():
    """A puck far ahead leaves a short travel: the strike speed is capped so that one step at it
    and the arm's stopping distance fit (room_speed), and final_speed solves its equation."""
    for travel in (0.04, 0.08, 0.2):
        v = room_speed(travel, 1.0 / 24.0)
        assert math.isclose(v / 24.0 + stopping_distance(v), travel, rel_tol=1e-9)
    u = final_speed(0.05, 0.8, 1.0 / 24.0)
    assert math.isclose((0.8 + u) / 48.0 + stopping_distance(u), 0.05, rel_tol=1e-9)
    assert final_speed(0.01, 0.8, 1.0 / 24.0) == 0.0


def test_expert_aims_against_the_drift_of_an_off_centre_com():
    model = SlideModel(drift=(3.0, 0.0))
    expert = StrikeExpert(1, model)
    props = STRIKING.nominal().copy()
    props[STRIKING.index("com_y")] = 0.02  # across the strike, +y in the world at yaw 0
    lineup = np.array([0.0, 0.0]) - np.array([1.0, 0.0]) * (CONTACT + STRIKE_GAP)
    expert(np.array([[0.0, 0.0, 0.0, -0.3, 0.0]]), props[None], np.array([[0.35, 0.0]]))
    # aim point 3 x 0.02 m to -y: the line-up point moves to +y, the strike points to -y
    for _ in range(60):
        lineup_y = 0.06 / 0.35 * (CONTACT + STRIKE_GAP)  # behind the puck on the aim line
        expert(np.array([[0.0, 0.0, 0.0, lineup[0], lineup_y]]), props[None], np.array([[0.35, 0.0]]))
        if expert.phase[0] == STRIKE:
            break
    assert expert.phase[0] == STRIKE and expert.direction[0, 1] < 0
    assert math.isclose(expert.direction[0, 1] / expert.direction[0, 0], -0.06 / 0.35, rel_tol=1e-6)


def test_a_calibrated_expert_strikes_pucks_into_the_target():
    """Drake: one calibration round of 60 strikes (speeds over a bracket), then 20 nominal
    pucks of random properties struck with the fitted model: most stop in the target."""
    from drake_pns.envs.drake_env import ManipulationEnv

    cfg = EnvConfig(task="striking", randomize_initial_state=True, object_xy_noise=0.06, object_x_extra=0.11)
    model, report = calibrate_slide_model(cfg, rounds=((60, 0.6, 1.3),), seed=3)
    r = report["rounds"][0]
    assert r["samples"] >= 50 and 0.4 < r["k_mean"] < 1.0  # d = k v^2/(2 mu g): k < 1, energy is lost
    env = ManipulationEnv(EnvConfig(task="striking"))
    rng = np.random.default_rng(5)
    expert = StrikeExpert(1, model)
    successes = 0
    for _ in range(20):
        obs = env.reset(rng)
        expert.reset()
        for _ in range(env.horizon_steps):
            result = env.step(expert(obs[None], env.properties[None], env.target[None])[0])
            obs = result.obs
            if result.terminated or result.truncated:
                break
        successes += result.success
    assert successes >= 14  # ~0.9 measured over 300 episodes with two calibration rounds


def test_clone_task_actor_fits_the_actions():
    torch.manual_seed(0)
    policy = make_task_policy("striking")
    n = 2048
    stack = torch.randn(n, 5, 5) * 0.1
    props = torch.rand(n, STRIKING.dim) * 2 - 1
    goal = torch.tensor([0.35, 0.0]).expand(n, 2)
    actions = torch.stack([0.5 * props[:, 1] + 0.2, -0.3 * stack[:, 0, 1] / 0.1], dim=1)  # smooth targets
    data = {"stack": stack, "props": props, "goal": goal, "actions": actions}
    before = ((policy.actor(policy.features(stack, props, goal)) - actions) ** 2).mean().item()
    std = policy.log_std.detach().clone()
    critic = [p.detach().clone() for p in policy.critic.parameters()]
    train, held_out = clone_task_actor(policy, data, 20, 256, torch.Generator().manual_seed(0))
    assert held_out < 0.05 * before and train < 0.05 * before
    assert torch.equal(policy.log_std.detach(), std)
    assert all(torch.equal(a, b) for a, b in zip(critic, policy.critic.parameters()))


def _tiny(total, **kw):
    return TaskPolicyConfig(
        vec=VecEnvConfig(
            env=EnvConfig(task="striking", closeness_bonus=20.0, randomize_initial_state=True),
            num_envs=8,
            num_workers=1,
        ),
        ppo=PPOConfig(minibatch_size=64, num_epochs=2),
        rollout_steps=8,
        total_env_steps=total,
        checkpoint_every=1,
        success_window=1,
        eval_every=0,
        warm_start_steps=160,
        warm_start_calibration_episodes=8,
        warm_start_epochs=2,
        warm_start_init_std=0.2,
        critic_warmup_updates=1,
        tensorboard=False,
        **kw,
    )


def test_task_policy_warm_start_runs_once_and_resumes(tmp_path):
    out = train_task_policy(_tiny(64), tmp_path)
    ws = out["warm_start"]
    assert ws["demonstration_env_steps"] == 160 and len(ws["calibration"]) == 2
    calib_steps = sum(r["env_steps"] for r in ws["calibration"])
    assert out["warm_start_env_steps"] == 160 + calib_steps and out["ppo_env_steps"] == 64
    assert out["env_steps"] == 64 + out["warm_start_env_steps"]
    saved = json.loads((tmp_path / "warm_start" / "slide_model.json").read_text())
    assert len(saved["model"]["k_coef"]) == 10
    assert "held_out_success_rate" in ws and (tmp_path / "best.pt").is_file()
    ckpt = load_checkpoint(tmp_path / "last.pt", "task_policy", "striking", STRIKING.names)
    assert ckpt["config"]["state"]["warm_start"]["demonstration_env_steps"] == 160
    # the first update trained only the critic: the std PPO starts from is the warm start's
    first = json.loads((tmp_path / "log.jsonl").read_text().splitlines()[0])
    assert math.isclose(first["action_std"], 0.2, rel_tol=1e-5)
    before = (tmp_path / "warm_start" / "slide_model.json").stat().st_mtime_ns
    out2 = train_task_policy(replace(_tiny(128)), tmp_path, resume=True)
    assert out2["ppo_env_steps"] == 128 and out2["warm_start_env_steps"] == out["warm_start_env_steps"]
    assert (tmp_path / "warm_start" / "slide_model.json").stat().st_mtime_ns == before  # not redone


def test_a_cached_warm_start_trains_the_same_policy(tmp_path):
    """The comparisons share one warm start's calibration and demonstrations
    (demonstration_cache): a run that reads them trains the same weights as the one that made
    them (on the uncached path) and counts the same env steps; a change of the demonstrations'
    settings makes new ones, a change of PPO's budget does not."""
    from drake_pns.training.task_policy import demonstration_key

    cache = tmp_path / "cache"
    made = train_task_policy(_tiny(64), tmp_path / "a", demonstration_cache=cache, log=lambda m: None)
    (entry,) = cache.glob("*.pt")
    read = train_task_policy(_tiny(64), tmp_path / "b", demonstration_cache=cache, log=lambda m: None)
    assert not made["warm_start"]["demonstrations_cached"] and read["warm_start"]["demonstrations_cached"]
    assert made["env_steps"] == read["env_steps"]
    weights = [
        load_checkpoint(tmp_path / d / "last.pt", "task_policy", "striking", STRIKING.names)["state_dict"]
        for d in "ab"
    ]
    weights = [w["policy"] for w in weights]
    for name, tensor in weights[0].items():
        assert torch.equal(tensor, weights[1][name]), name
    assert (tmp_path / "b" / "warm_start" / "slide_model.json").read_text() == (
        tmp_path / "a" / "warm_start" / "slide_model.json"
    ).read_text()
    teacher = {"teacher": "drake_pns.envs.expert.StrikeExpert"}
    assert entry.stem == demonstration_key(_tiny(64), teacher)
    assert demonstration_key(replace(_tiny(64), warm_start_action_noise=0.2), teacher) != entry.stem
    assert demonstration_key(replace(_tiny(64), vec=replace(_tiny(64).vec, seed=1)), teacher) != entry.stem
    assert demonstration_key(_tiny(128), teacher) == entry.stem  # PPO's budget is not the warm start's


def test_edge_pushing_warm_start_clones_the_edge_strike_expert(tmp_path):
    """Edge Pushing's expert warm start calibrates the Edge strike expert's slide model (two
    rounds, as Striking's) and takes its demonstrations from it; the clone's actions follow them."""
    cfg = replace(_tiny(64), vec=VecEnvConfig(env=EnvConfig(task="edge_pushing"), num_envs=8, num_workers=1))
    out = train_task_policy(cfg, tmp_path)
    ws = out["warm_start"]
    assert ws["teacher"] == "drake_pns.envs.expert.EdgeStrikeExpert" and len(ws["calibration"]) == 2
    assert ws["demonstration_env_steps"] == 160 and ws["bc_train_mse"] < 1.0
    model = json.loads((tmp_path / "warm_start" / "slide_model.json").read_text())["model"]
    assert len(model["k_coef"]) == 10


def test_the_push_expert_is_refused_for_striking():
    with pytest.raises(ValueError, match="edge_pushing"):
        EdgePushExpert(2, "striking")


def test_edge_strike_expert_releases_the_box_short_of_its_release_x():
    """EdgeStrikeExpert (Edge Pushing with the box released short of the target): the pusher,
    lagging as the arm does, never passes release_x, the box slides on past where it left the
    pusher, and a faster strike (a smaller speed_scale, which scales the slide factor) slides it
    further."""
    from drake_pns.envs.drake_env import ManipulationEnv
    from drake_pns.envs.expert import EdgeStrikeExpert
    from drake_pns.training.pipeline import PipelineConfig

    env_cfg = replace(PipelineConfig.for_task("edge_pushing").resolved().task_policy.vec.env, mode="task")
    env = ManipulationEnv(replace(env_cfg, randomize_initial_state=False, exploration_start_probability=0.0))
    final = []
    for scale in (0.5, 2.0):
        obs = env.reset(np.random.default_rng(0))  # mu_d 0.117
        expert = EdgeStrikeExpert(1, release_x=0.55)
        expert.reset()
        expert.speed_scale[0] = scale
        pusher_x = []
        for _ in range(60):
            obs = env.step(expert(obs[None], env.properties[None], env.target[None])[0]).obs
            pusher_x.append(env.sim.pusher_xy()[0])
        assert max(pusher_x) <= 0.55 and expert.phase[0] == 2  # stopped
        final.append(env.sim.object_pose()[0])
    # the box's centre leaves the pusher at <= 0.55 + 0.015 + 0.05 m
    assert 0.63 < final[1] < final[0] - 0.03
    with pytest.raises(ValueError, match="edge_pushing"):
        EdgeStrikeExpert(1, task="striking")


def test_estimated_policy_warm_start_clones_the_actor_on_the_fitted_estimate(tmp_path, monkeypatch):
    """A policy with its own estimator (the dr_stack_est baseline): the warm start fits the
    estimator to the demonstrations before the actor is cloned, every PPO update regresses it on
    its rollout, and a resumed run continues with the estimator's optimizer."""
    import drake_pns.training.task_policy as tp

    at_cloning = {}

    def clone(policy, data, *args):
        with torch.no_grad():
            at_cloning["mse"] = ((policy.history_estimate(data["stack"]) - data["props"]) ** 2).mean().item()
        return clone_task_actor(policy, data, *args)

    monkeypatch.setattr(tp, "clone_task_actor", clone)
    out = train_task_policy(_tiny(64, property_input="estimated", eval_episodes=10), tmp_path)
    ws = out["warm_start"]
    assert ws["estimator_mse"] < ws["estimator_mse_before"]
    assert at_cloning["mse"] == pytest.approx(ws["estimator_mse"], rel=1e-4)  # fitted, then cloned
    updates = [json.loads(line) for line in (tmp_path / "log.jsonl").read_text().splitlines()]
    assert len(updates) == 1 and updates[0]["estimator_mse"] < updates[0]["estimator_mse_before"]
    ckpt = load_checkpoint(tmp_path / "last.pt", "task_policy", "striking", STRIKING.names)
    assert {"policy", "optimizer", "estimator_optimizer"} <= set(ckpt["state_dict"])
    out2 = train_task_policy(_tiny(128, property_input="estimated", eval_episodes=10), tmp_path, resume=True)
    assert out2["ppo_env_steps"] == 128


def test_recurrent_policy_warm_start_clones_the_demonstrations_as_sequences(tmp_path):
    """DR+LSTM's policy (dr_lstm): the demonstrations (step-major samples) become per-environment
    sequences of [newest observation, goal]; the warm start and two anchored PPO updates run,
    and the checkpoint loads as the recurrent policy."""
    from drake_pns.bundle import load_task_policy
    from drake_pns.training.task_policy import _as_sequences

    policy = make_task_policy("striking", property_input="none", recurrent=True)
    S, N = 6, 2  # 3 steps of 2 environments
    data = {
        "stack": torch.arange(S * 5 * 5, dtype=torch.float32).reshape(S, 5, 5),
        "goal": torch.arange(S * 2, dtype=torch.float32).reshape(S, 2),
        "actions": torch.arange(S * 2, dtype=torch.float32).reshape(S, 2),
        "dones": torch.tensor([False, False, True, False, False, False]),
    }
    seq = _as_sequences(policy, data, N)
    assert seq["obs"].shape == (3, 2, 7) and seq["dones"][1].tolist() == [True, False]
    assert torch.equal(seq["obs"][1, 0], torch.cat([data["stack"][2, 0], data["goal"][2]]))  # step 1, env 0
    assert torch.equal(seq["actions"][2, 1], data["actions"][5])
    cfg = _tiny(128, property_input="none", recurrent=True, eval_episodes=10)
    cfg = replace(cfg, ppo=replace(cfg.ppo, anchor_kl_coef=1.0))  # as the presets' anchored PPO
    out = train_task_policy(cfg, tmp_path)
    ws = out["warm_start"]
    assert math.isfinite(ws["bc_train_mse"]) and math.isfinite(ws["bc_held_out_mse"])
    assert out["ppo_env_steps"] == 128 and out["updates"] == 2
    # the KL to the cloned policy on the rollout's sequences: 0 while the actor is frozen (the
    # critic warm-up update), then > 0 once PPO moves it
    kl = [json.loads(x)["anchor_kl"] for x in (tmp_path / "log.jsonl").read_text().splitlines()]
    assert kl[0] == 0.0 and kl[1] > 0.0
    loaded = load_task_policy(tmp_path / "best.pt", "striking")
    assert loaded.recurrent and loaded.hparams == policy.hparams


EDGE_TEACHER = "models/warm_starts/edge_pushing_planar_task_policy.pt"


def test_a_teacher_policy_warm_start_needs_no_expert(tmp_path, monkeypatch):
    """warm_start_teacher: a privileged checkpoint's deterministic actions are the
    demonstrations (any task, no slide-model calibration); the report names the teacher."""
    from pathlib import Path

    from drake_pns.config import ConfigError

    monkeypatch.chdir(Path(__file__).resolve().parents[1])
    cfg = TaskPolicyConfig(
        vec=VecEnvConfig(env=EnvConfig(task="edge_pushing"), num_envs=8, num_workers=1),
        ppo=PPOConfig(minibatch_size=32, num_epochs=1),
        rollout_steps=8,
        total_env_steps=64,
        checkpoint_every=1,
        eval_every=0,
        warm_start_steps=64,
        warm_start_epochs=2,
        warm_start_teacher=EDGE_TEACHER,
        critic_warmup_updates=1,
        tensorboard=False,
    )
    out = train_task_policy(cfg, tmp_path / "run", log=lambda m: None)
    ws = out["warm_start"]
    assert ws["teacher"] == EDGE_TEACHER and len(ws["teacher_weights_id"]) > 0
    assert ws["calibration"] == [] and ws["demonstration_env_steps"] == 64
    assert out["warm_start_env_steps"] == 64 and out["ppo_env_steps"] == 64
    assert math.isfinite(ws["bc_held_out_mse"])
    assert not (tmp_path / "run" / "warm_start" / "slide_model.json").exists()
    with pytest.raises(ConfigError, match="no checkpoint at"):
        train_task_policy(replace(cfg, warm_start_teacher=str(tmp_path / "absent.pt")), tmp_path / "b")
    with pytest.raises(ConfigError, match="needs warm_start_steps"):
        replace(cfg, warm_start_steps=0)
