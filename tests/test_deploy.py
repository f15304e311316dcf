"""The deployed LeafSystems equal their torch modules, the switcher latches, the command path
clamps, resets restore every state, and the one diagram runs a short Striking episode."""

import numpy as np
import pytest
import torch
from pydrake.geometry import Meshcat, MeshcatParams
from pydrake.systems.analysis import InitializeParams, Simulator

from drake_pns import layout
from drake_pns.bundle import make_task_policy, untrained_bundle
from drake_pns.deploy.diagram import BuildDeployedDiagram, run_episode
from drake_pns.deploy.systems import (
    ActionToVelocity,
    EstimatorSystem,
    ExplorationPolicySystem,
    ObservationSystem,
    SwitcherSystem,
    TaskPolicySystem,
)
from drake_pns.envs.drake_env import scale_action
from drake_pns.envs.observation import ObservationNoise, true_observation
from drake_pns.learning.networks import ObservationHistory
from drake_pns.properties import property_set
from drake_pns.scene.iiwa import (
    IIWA_Q_LOWER,
    IIWA_Q_UPPER,
    IIWA_V_MAX,
    BuildArmOnlyDiagram,
    CalcTipPose,
    SolveTipIK,
    controller_handles,
    iiwa_base_pose,
)

DT = 1.0 / 24.0
P = property_set("striking").dim
REQUIRED_NAMES = {
    "plant",
    "scene_graph",
    "observation",
    "estimator",
    "exploration_policy",
    "task_policy",
    "switcher",
    "diff_ik",
}


@pytest.fixture(scope="module")
def bundle():
    return untrained_bundle("striking", seed=0)


@pytest.fixture(scope="module")
def deployed():
    """Thresholds far above any std: the switch fires at step 0, so the task policy acts."""
    return BuildDeployedDiagram("striking", untrained_bundle("striking", seed=0, thresholds=np.full(P, 10.0)))


def drive(system, steps, context=None, reseed=None):
    """Feed step k's inputs (a dict port name -> value per step), read step k's outputs, then
    let the update at t_{k+1} consume them (see drake_pns.deploy.systems' timing notes)."""
    context = system.CreateDefaultContext() if context is None else context
    simulator = Simulator(system, context)
    outputs = []
    for k, inputs in enumerate(steps):
        for name, value in inputs.items():
            system.GetInputPort(name).FixValue(context, np.asarray(value, dtype=float))
        if k == 0:
            if reseed is not None:
                reseed(context)
            simulator.Initialize()
        outputs.append(
            {
                system.get_output_port(i).get_name(): system.get_output_port(i).Eval(context).copy()
                for i in range(system.num_output_ports())
            }
        )
        simulator.AdvanceTo((k + 1.5) * DT)
    return outputs


def sample(system, poses, context=None, reseed=None):
    """The ObservationSystem samples its inputs at Initialize() and at each t_k: set pose k,
    then pass the event at t_k, then read observation k."""
    context = system.CreateDefaultContext() if context is None else context
    simulator = Simulator(system, context)
    outputs = []
    for k, p in enumerate(poses):
        system.GetInputPort("object_pose").FixValue(context, p[:3])
        system.GetInputPort("pusher_xy").FixValue(context, p[3:])
        if k == 0:
            if reseed is not None:
                reseed(context)
            simulator.Initialize()
        else:
            simulator.AdvanceTo((k + 0.5) * DT)
        outputs.append(system.GetOutputPort("observation").Eval(context).copy())
    return outputs


def random_observations(n=6, seed=1):
    rng = np.random.default_rng(seed)
    return rng.normal(size=(n, 5)) * [0.1, 0.1, 1.0, 0.1, 0.1]


def obs_inputs(obs):
    return [{"observation": o} for o in obs]


# -- each LeafSystem equals a direct call of its module ----------------------------------------
def test_observation_system_applies_the_training_noise_model_with_the_same_seed():
    poses = random_observations()
    system = ObservationSystem(seed=7)
    out = sample(system, poses)
    rng = np.random.default_rng(7)
    noise = ObservationNoise()
    noise.reset(rng)
    for k, p in enumerate(poses):
        np.testing.assert_array_equal(out[k], noise(rng, true_observation(p[:3], p[3:])))
    clean = sample(ObservationSystem(noise=False), poses)
    for k, p in enumerate(poses):
        np.testing.assert_array_equal(clean[k], true_observation(p[:3], p[3:]))


def test_estimator_system_equals_ensemble_steps(bundle):
    obs = random_observations()
    out = drive(EstimatorSystem(bundle.estimator), obs_inputs(obs))
    with torch.inference_mode():
        state = bundle.estimator.initial_state(1)
        for k, o in enumerate(obs):
            est, state = bundle.estimator.step(torch.tensor(o, dtype=torch.float32)[None], state)
            var = est.var.double().numpy()[0]
            np.testing.assert_array_equal(out[k]["estimate"], est.mean.double().numpy()[0])
            np.testing.assert_array_equal(out[k]["variance"], var)
            np.testing.assert_array_equal(out[k]["uncertainty"], np.sqrt(var))


def test_exploration_policy_system_equals_the_net_deterministic_and_clipped(bundle):
    obs = random_observations()
    out = drive(ExplorationPolicySystem(bundle.exploration_policy), obs_inputs(obs))
    net = bundle.exploration_policy
    with torch.inference_mode():
        hidden = net.initial_hidden(1)
        for k, o in enumerate(obs):
            action, _, _, hidden = net.act(
                torch.tensor(o, dtype=torch.float32)[None], hidden, deterministic=True
            )
            np.testing.assert_array_equal(out[k]["action"], np.clip(action.double().numpy()[0], -1, 1))


def _task_policy_variant(bundle, variant):
    """The bundle's task policy, or a baseline's (drake_pns.baselines) of the same task."""
    if variant == "privileged":
        return bundle.task_policy
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(4)
        if variant == "adapted":  # rma's deployed policy
            return make_task_policy("striking", property_input="encoded").adapted().eval()
        return make_task_policy("striking", property_input=variant).eval()


@pytest.mark.parametrize("variant", ["privileged", "none", "estimated", "adapted"])
def test_task_policy_system_equals_the_net_on_the_same_history(bundle, variant):
    obs = random_observations(7)
    props = np.random.default_rng(2).uniform(-1, 1, size=(7, P))
    goal = np.array(layout.STRIKING.target_center)
    steps = [{"observation": o, "estimate": e} for o, e in zip(obs, props)]
    policy = _task_policy_variant(bundle, variant)
    out = drive(TaskPolicySystem(policy, goal), steps)
    hist = ObservationHistory(1, 5)
    with torch.inference_mode():
        for k, (o, e) in enumerate(zip(obs, props)):
            o_t = torch.tensor(o, dtype=torch.float32)[None]
            stack = hist.reset(o_t) if k == 0 else hist.push(o_t, torch.zeros(1, dtype=torch.bool))
            action, _ = policy.act(
                stack,
                torch.tensor(e, dtype=torch.float32)[None],
                torch.tensor(goal, dtype=torch.float32)[None],
                deterministic=True,
            )
            np.testing.assert_array_equal(out[k]["action"], np.clip(action.double().numpy()[0], -1, 1))


def test_task_policy_system_refuses_a_recurrent_policy():
    recurrent = make_task_policy("striking", property_input="none", recurrent=True)
    with pytest.raises(ValueError, match="training simulator only"):
        TaskPolicySystem(recurrent, [0.35, 0.0])


# -- the switcher ------------------------------------------------------------------------------
def switcher_steps(uncertainties):
    return [
        {
            "estimate": np.full(P, float(k)),
            "uncertainty": np.full(P, u),
            "exploration_action": [-0.5, 0.0],
            "task_action": [0.5, 0.25],
        }
        for k, u in enumerate(uncertainties)
    ]


def test_switcher_latches_the_estimate_and_never_switches_back():
    out = drive(SwitcherSystem(np.full(P, 0.5), time_cap_s=None), switcher_steps([1, 1, 1, 0.1, 1, 1, 2]))
    assert [o["mode"][0] for o in out] == [0, 0, 0, 1, 1, 1, 1]
    for k, o in enumerate(out):
        if k < 3:  # before: the current estimate, the exploration action, no switch time
            np.testing.assert_array_equal(o["latched_estimate"], np.full(P, k))
            np.testing.assert_array_equal(o["action"], [-0.5, 0.0])
            assert np.isnan(o["switch_time"][0])
        else:  # from the switch step on: frozen at step 3's estimate, the task action
            np.testing.assert_array_equal(o["latched_estimate"], np.full(P, 3.0))
            np.testing.assert_array_equal(o["action"], [0.5, 0.25])
            assert o["switch_time"][0] == pytest.approx(3 * DT)


def test_switcher_switches_at_the_time_cap():
    system = SwitcherSystem(np.full(P, 0.5), time_cap_s=0.2)
    out = drive(system, switcher_steps([1.0] * 8))
    # t_k = k / 24 s: step 5 (0.208 s) is the first at or past the 0.2 s cap.
    assert [o["mode"][0] for o in out] == [0, 0, 0, 0, 0, 1, 1, 1]
    assert out[5]["switch_time"][0] == pytest.approx(5 * DT)
    np.testing.assert_array_equal(out[-1]["latched_estimate"], np.full(P, 5.0))


def test_switcher_waits_for_the_minimum_exploration_time():
    # certain from step 1 on; the 0.1 s floor holds the switch until step 3 (0.125 s)
    system = SwitcherSystem(np.full(P, 0.5), time_cap_s=1.0, min_time_s=0.1)
    context = system.CreateDefaultContext()
    out = drive(system, switcher_steps([1] + [0.1] * 5), context)
    assert [o["mode"][0] for o in out] == [0, 0, 0, 1, 1, 1]
    assert out[3]["switch_time"][0] == pytest.approx(3 * DT)
    assert system.status(context)["reason"] == "min_time"  # the floor, not the uncertainty, decided


# -- the command path --------------------------------------------------------------------------
def test_action_scaling_is_the_environments():
    system = ActionToVelocity(layout.STRIKING.max_pusher_speed)
    ctx = system.CreateDefaultContext()
    for action in ([0.3, -0.2], [1.0, 1.0], [5.0, -3.0], [-2.0, 0.0]):
        system.get_input_port().FixValue(ctx, action)
        v = system.get_output_port().Eval(ctx)
        np.testing.assert_allclose(
            v, scale_action(action, layout.STRIKING.max_pusher_speed), rtol=0, atol=1e-15
        )
        assert np.hypot(*v) <= layout.STRIKING.max_pusher_speed + 1e-12


def test_command_path_stops_the_tip_at_the_workspace_edge_within_joint_limits():
    ws = layout.STRIKING.pusher_workspace
    # The deployed command path (iiwa_scene uses the same AddPlanarDiffIK), with the arm alone.
    diagram, plant, iiwa, diffik = BuildArmOnlyDiagram(
        iiwa_base_pose("striking"), time_step=0.002, control_dt=0.005, workspace=ws
    )
    root = diagram.CreateDefaultContext()
    cp = diffik.controller_plant
    q0 = SolveTipIK(
        cp,
        cp.CreateDefaultContext(),
        controller_handles(diffik),
        [0.05, 0.1, diffik.tip_height],
        diffik.q_nominal,
    )
    diffik.reset(root, q0)
    to_velocity = ActionToVelocity(layout.STRIKING.max_pusher_speed)
    scaling_ctx = to_velocity.CreateDefaultContext()
    to_velocity.get_input_port().FixValue(scaling_ctx, [1.0, 1.0])  # full speed out of the +x, +y corner
    diagram.get_input_port(0).FixValue(root, to_velocity.get_output_port().Eval(scaling_ctx))
    simulator = Simulator(diagram, root)
    simulator.Initialize()
    plant_ctx = plant.GetMyContextFromRoot(root)
    qdot_ratio, q_margin = 0.0, np.inf
    for i in range(1, 41):
        simulator.AdvanceTo(i * 0.02)
        q, v = plant.GetPositions(plant_ctx), plant.GetVelocities(plant_ctx)
        qdot_ratio = max(qdot_ratio, np.max(np.abs(v) / IIWA_V_MAX))
        q_margin = min(q_margin, np.min(IIWA_Q_UPPER - q), np.min(q - IIWA_Q_LOWER))
    desired = diffik.tip_pose.GetOutputPort("p_WTip_desired").Eval(diffik.tip_pose.GetMyContextFromRoot(root))
    tip = CalcTipPose(plant, plant_ctx, iiwa).translation()
    np.testing.assert_allclose(desired[:2], [ws.x_max, ws.y_max])  # the command is clamped
    assert tip[0] <= ws.x_max + 0.005 and tip[1] <= ws.y_max + 0.005  # and the arm stops there
    assert np.linalg.norm(tip[:2] - [ws.x_max, ws.y_max]) < 0.01
    assert q_margin > 0.0 and qdot_ratio < 1.0


# -- resets ------------------------------------------------------------------------------------
def test_leaf_system_resets_restore_every_state(bundle):
    obs = random_observations()
    cases = [
        (EstimatorSystem(bundle.estimator), obs_inputs(obs)),
        (ExplorationPolicySystem(bundle.exploration_policy), obs_inputs(obs)),
        (
            TaskPolicySystem(bundle.task_policy, [0.35, 0.0]),
            [{"observation": o, "estimate": np.zeros(P)} for o in obs],
        ),
        (SwitcherSystem(np.full(P, 0.5), 0.1), switcher_steps([1.0] * 6)),
    ]
    for system, steps in cases:
        ctx = system.CreateDefaultContext()
        first = drive(system, steps, ctx)
        system.SetDefaultContext(ctx)
        ctx.SetTime(0.0)
        again = drive(system, steps, ctx)
        for a, b in zip(first, again):
            for name in a:
                np.testing.assert_array_equal(a[name], b[name], err_msg=f"{system.get_name()} {name}")
    system = ObservationSystem(seed=3)
    ctx = system.CreateDefaultContext()
    first = sample(system, obs, ctx, reseed=lambda c: system.set_seed(c, 11))
    system.SetDefaultContext(ctx)
    ctx.SetTime(0.0)
    again = sample(system, obs, ctx, reseed=lambda c: system.set_seed(c, 11))
    other = sample(system, obs, system.CreateDefaultContext(), reseed=lambda c: system.set_seed(c, 12))
    for a, b, c in zip(first, again, other):
        np.testing.assert_array_equal(a, b)
        assert not np.array_equal(a, c)


def advance(system, steps, context=None, first_step=0):
    """drive() and sample() for any system, from any step: `steps` are the inputs of steps
    first_step, first_step + 1, ... (a context advanced through the steps before, or a fresh
    one); initialisation events run at step 0 only. Returns each step's outputs."""
    context = system.CreateDefaultContext() if context is None else context
    samples = system.HasInputPort("pusher_xy")  # the ObservationSystem samples at t_k
    simulator = Simulator(system, context)
    outputs = []
    for k, inputs in enumerate(steps, start=first_step):
        for name, value in inputs.items():
            system.GetInputPort(name).FixValue(context, np.asarray(value, dtype=float))
        if k == first_step:
            simulator.Initialize(InitializeParams(suppress_initialization_events=k > 0))
        if samples and k > 0:
            simulator.AdvanceTo((k + 0.5) * DT)
        outputs.append(
            {
                system.get_output_port(i).get_name(): system.get_output_port(i).Eval(context).copy()
                for i in range(system.num_output_ports())
            }
        )
        if not samples:
            simulator.AdvanceTo((k + 1.5) * DT)
    return outputs


def test_cloned_contexts_advance_independently_mid_episode(bundle):
    """Clone each stateful system's context after 3 steps, advance the original, then the
    clone on other inputs: each run equals a fresh one on its own inputs."""
    k = 3
    obs_a, obs_b = random_observations(6, seed=1), random_observations(6, seed=2)
    obs_b[:k] = obs_a[:k]
    props = np.random.default_rng(2).uniform(-1, 1, size=(6, P))
    cases = [
        (lambda: EstimatorSystem(bundle.estimator), [{"observation": o} for o in (obs_a, obs_b)]),
        (
            lambda: ExplorationPolicySystem(bundle.exploration_policy),
            [{"observation": o} for o in (obs_a, obs_b)],
        ),
        (
            lambda: TaskPolicySystem(bundle.task_policy, [0.35, 0.0]),
            [{"observation": o, "estimate": props} for o in (obs_a, obs_b)],
        ),
        (
            lambda: ObservationSystem(seed=3),
            [{"object_pose": o[:, :3], "pusher_xy": o[:, 3:]} for o in (obs_a, obs_b)],
        ),
    ]
    for make, inputs in cases:
        # per-step input dicts of runs a and b (equal in the first k steps)
        steps_a, steps_b = ([{n: v[j] for n, v in run.items()} for j in range(6)] for run in inputs)
        system = make()
        ctx = system.CreateDefaultContext()
        advance(system, steps_a[:k], ctx)
        clone = ctx.Clone()
        out_a = advance(system, steps_a[k:], ctx, first_step=k)
        out_b = advance(system, steps_b[k:], clone, first_step=k)
        for got, steps in ((out_a, steps_a), (out_b, steps_b)):
            fresh = make()
            for g, w in zip(got, advance(fresh, steps)[k:]):
                for name in w:
                    np.testing.assert_array_equal(g[name], w[name], err_msg=f"{fresh.get_name()} {name}")
        assert not np.array_equal(out_a[-1][name], out_b[-1][name])  # the runs did differ


def test_episode_reset_reproduces_an_episode(deployed):
    props = property_set("striking").sample(np.random.default_rng(4))
    first = run_episode(deployed, props, seed=5, max_time_s=0.25)
    run_episode(deployed, property_set("striking").nominal(), seed=6, max_time_s=0.25)
    again = run_episode(deployed, props, seed=5, max_time_s=0.25)
    for key in first["log"]:
        np.testing.assert_array_equal(first["log"][key], again["log"][key], err_msg=key)
    assert first["estimated_properties"] == again["estimated_properties"]


# -- the diagram -------------------------------------------------------------------------------
@pytest.mark.parametrize("task", ["striking", "edge_pushing"])
def test_diagram_has_the_named_subsystems(task):
    meshcat = Meshcat(MeshcatParams(host="localhost", port=0))
    deployed = BuildDeployedDiagram(task, untrained_bundle(task, seed=0), meshcat=meshcat)
    names = set(deployed.systems)
    assert REQUIRED_NAMES | {"meshcat_visualizer"} <= names
    for name in REQUIRED_NAMES:
        assert deployed.diagram.GetSubsystemByName(name) is deployed.systems[name]


def test_run_episode_smoke_striking(deployed):
    pset = property_set("striking")
    props = pset.sample(np.random.default_rng(0))
    result = run_episode(deployed, props, seed=1, max_time_s=0.5)
    for key in (
        "success",
        "switch_time_s",
        "switched",
        "true_properties",
        "estimated_properties",
        "uncertainties",
        "final_object_xy",
        "sim_time_s",
        "wall_s",
        "realtime_factor",
        "log",
        "diverged",
    ):
        assert key in result
    assert not result["diverged"] and result["terminated_by"] == "max_time"
    assert result["switched"] and result["switch_time_s"] == 0.0  # every std is under 10
    assert result["true_properties"] == pset.to_mapping(props)
    n = result["steps"]
    assert n == 12 and result["sim_time_s"] == pytest.approx(0.5)
    np.testing.assert_allclose(result["log"]["time_s"], np.arange(n) * DT)
    assert result["log"]["estimate"].shape == (n, P) and np.all(result["log"]["mode"] == 1.0)
    # The latched estimate is step 0's, in physical units, inside the property ranges.
    np.testing.assert_allclose(list(result["estimated_properties"].values()), result["log"]["estimate"][0])
    assert np.all(np.array(list(result["uncertainties"].values())) > 0)
    print(
        f"striking smoke episode: {result['sim_time_s']:.2f} s simulated, "
        f"realtime factor {result['realtime_factor']:.2f}"
    )


def test_diagram_acts_on_the_same_steps_observation_without_added_latency(deployed):
    """Replaying the logged (noisy) observations through the torch modules gives the logged
    estimates and actions step for step: observation k -> estimate k -> action k."""
    pset, b = property_set("striking"), deployed.bundle
    result = run_episode(deployed, pset.nominal(), seed=2, max_time_s=0.25)
    obs = torch.tensor(result["log"]["observation"], dtype=torch.float32)
    goal = torch.tensor(layout.STRIKING.target_center, dtype=torch.float32)[None]
    hist = ObservationHistory(1, 5)
    with torch.inference_mode():
        state = b.estimator.initial_state(1)
        for k in range(len(obs)):
            est, state = b.estimator.step(obs[k : k + 1], state)
            np.testing.assert_allclose(
                result["log"]["estimate"][k],
                pset.denormalize(est.mean.double().numpy()[0]),
                rtol=0,
                atol=1e-12,
            )
            if k == 0:
                latched = est.mean  # the switch fires at step 0 (thresholds 10)
            stack = (
                hist.reset(obs[:1]) if k == 0 else hist.push(obs[k : k + 1], torch.zeros(1, dtype=torch.bool))
            )
            action, _ = b.task_policy.act(stack, latched, goal, deterministic=True)
            np.testing.assert_allclose(
                result["log"]["action"][k], np.clip(action.double().numpy()[0], -1, 1), rtol=0, atol=1e-12
            )


def test_diverged_simulation_is_a_flagged_failure(deployed):
    real = deployed.simulator

    class Diverging:
        def Initialize(self):
            return real.Initialize()

        def AdvanceTo(self, t):
            raise RuntimeError("non-finite pose")

    deployed.simulator = Diverging()
    try:
        result = run_episode(deployed, property_set("striking").nominal(), seed=0, max_time_s=0.5)
    finally:
        deployed.simulator = real
    assert result["diverged"] and result["failure"] and not result["success"]
    assert result["terminated_by"] == "diverged" and "non-finite" in result["error"]


@pytest.mark.parametrize("task", ["striking", "edge_pushing"])
def test_the_deployed_arm_starts_in_the_posture_the_arm_calibration_measures(task):
    """The deployed diagram's start joint angles are pns calibrate arm's (one definition:
    iiwa.start_joint_angles), inside the data sheet's joint range with a margin. Seeded from
    nominal_guess alone, the overhead Edge arm started with joint 1 at its limit."""
    from drake_pns.scene.arm_calibration import ArmRig
    from drake_pns.scene.iiwa import IIWA_Q_LOWER, IIWA_Q_UPPER
    from drake_pns.tasks import get_task

    deployed = BuildDeployedDiagram(task, untrained_bundle(task))
    rig = ArmRig(task)
    np.testing.assert_allclose(
        deployed.q_start, rig.start_angles(get_task(task).layout.pusher_start), atol=1e-6
    )
    q = deployed.q_start
    assert np.max(np.where(q >= 0, q / IIWA_Q_UPPER, q / IIWA_Q_LOWER)) < 0.9
