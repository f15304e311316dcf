"""Task and exploration policies: shapes, log-prob consistency, history and hidden-state resets."""

import math

import pytest
import torch

from drake_pns.envs.observation import OBS_DIM
from drake_pns.learning.imitation import actor_parameters, clone_recurrent_actor, fit_history_module
from drake_pns.learning.networks import (
    HISTORY_LENGTH,
    LATENT_DIM,
    ExplorationPolicyNet,
    ObservationHistory,
    TaskPolicyNet,
    push_history,
)

N, P, A = 4, 6, 2


def _task_inputs(n=N):
    torch.manual_seed(0)
    return torch.randn(n, HISTORY_LENGTH, OBS_DIM), torch.rand(n, P) * 2 - 1, torch.randn(n, 2)


def _task_net(**kw):
    torch.manual_seed(0)
    return TaskPolicyNet(obs_dim=OBS_DIM, num_props=P, action_dim=A, **kw)


def test_task_policy_shapes_and_layers():
    net = _task_net()
    obs, props, goal = _task_inputs()
    action, log_prob = net.act(obs, props, goal)
    assert action.shape == (N, A) and log_prob.shape == (N,)
    log_prob2, entropy, value, *_ = net.evaluate(obs, props, goal, action)
    assert entropy.shape == value.shape == (N,)
    assert net.value(obs, props, goal).shape == (N,)
    sizes = [m.out_features for m in net.actor if isinstance(m, torch.nn.Linear)]
    assert sizes == [256, 128, 64, A]
    assert [m.out_features for m in net.critic if isinstance(m, torch.nn.Linear)] == [256, 128, 64, 1]
    assert net.actor[0].in_features == HISTORY_LENGTH * OBS_DIM + P + 2
    with pytest.raises(ValueError, match="obs_stack"):
        net.act(obs[:, :3], props, goal)


def test_task_policy_log_prob_consistent_with_evaluate_and_gaussian():
    net = _task_net(init_std=0.5)
    obs, props, goal = _task_inputs()
    action, log_prob = net.act(obs, props, goal)
    log_prob2, entropy, *_ = net.evaluate(obs, props, goal, action)
    assert torch.allclose(log_prob, log_prob2)
    mean, _ = net.act(obs, props, goal, deterministic=True)
    std = 0.5
    by_hand = (-0.5 * ((action - mean) / std) ** 2 - math.log(std) - 0.5 * math.log(2 * math.pi)).sum(-1)
    assert torch.allclose(log_prob, by_hand, atol=1e-5)
    assert torch.allclose(entropy, torch.full((N,), A * (0.5 + 0.5 * math.log(2 * math.pi) + math.log(std))))
    fwd_mean, fwd_std, fwd_value = net(obs, props, goal)
    assert torch.equal(fwd_mean, mean) and torch.allclose(fwd_std, torch.full((N, A), std))
    assert torch.equal(fwd_value, net.value(obs, props, goal))


def test_task_policy_normalisation_buffers_in_state_dict():
    mean, std = torch.arange(OBS_DIM, dtype=torch.float32), torch.full((OBS_DIM,), 2.0)
    net = _task_net(obs_mean=mean, obs_std=std, goal_mean=[1.0, 0.0], goal_std=[0.1, 0.1])
    sd = net.state_dict()
    assert torch.equal(sd["obs_norm.mean"], mean) and torch.equal(
        sd["goal_norm.std"], torch.tensor([0.1, 0.1])
    )
    # shifting the inputs by the mean and scaling by std gives the same output as the plain net
    plain = _task_net()
    obs, props, goal = _task_inputs()
    a, _ = plain.act(obs, props, goal, deterministic=True)
    b, _ = net.act(obs * std + mean, props, goal * 0.1 + torch.tensor([1.0, 0.0]), deterministic=True)
    assert torch.allclose(a, b, atol=1e-5)
    reloaded = _task_net()
    reloaded.load_state_dict(sd)
    assert torch.equal(reloaded.obs_norm.mean, mean)


def test_history_push_and_reset_fill():
    hist = ObservationHistory(2, 1, length=3)
    assert hist.reset(torch.tensor([[1.0], [10.0]]))[:, :, 0].tolist() == [[1, 1, 1], [10, 10, 10]]
    hist.push(torch.tensor([[2.0], [20.0]]), torch.tensor([False, False]))
    stack = hist.push(torch.tensor([[3.0], [30.0]]), torch.tensor([False, True]))
    # env 0: newest first; env 1: its episode ended, the new first observation fills the stack
    assert stack[:, :, 0].tolist() == [[3, 2, 1], [30, 30, 30]]
    stack = hist.push(torch.tensor([[4.0], [40.0]]), torch.tensor([False, False]))
    assert stack[:, :, 0].tolist() == [[4, 3, 2], [40, 30, 30]]
    assert push_history(stack, torch.zeros(2, 1), torch.zeros(2, dtype=torch.bool)).shape == (2, 3, 1)


def _exp_net():
    torch.manual_seed(0)
    return ExplorationPolicyNet(obs_dim=OBS_DIM, action_dim=A, init_std=0.3)


def test_exploration_policy_shapes_and_separate_memories():
    net = _exp_net()
    hidden = net.initial_hidden(N)
    assert len(hidden) == 4 and all(h.shape == (1, N, 128) for h in hidden)
    action, log_prob, value, hidden = net.act(torch.randn(N, OBS_DIM), hidden)
    assert action.shape == (N, A) and log_prob.shape == value.shape == (N,)
    assert net.actor.lstm is not net.critic.lstm
    assert [m.out_features for m in net.actor.mlp if isinstance(m, torch.nn.Linear)] == [256, 64, A]
    assert net.value(torch.randn(N, OBS_DIM), hidden).shape == (N,)


def test_exploration_reset_hidden_equals_fresh():
    net = _exp_net()
    hidden = net.initial_hidden(3)
    for _ in range(3):
        *_, hidden = net.act(torch.randn(3, OBS_DIM), hidden)
    done = torch.tensor([False, True, False])
    hidden = net.reset_hidden(hidden, done)
    obs = torch.randn(3, OBS_DIM)
    a, _, v, _ = net.act(obs, hidden, deterministic=True)
    a0, _, v0, _ = net.act(obs, net.initial_hidden(3), deterministic=True)
    assert torch.allclose(a[1], a0[1]) and torch.allclose(v[1], v0[1])
    assert not torch.allclose(v[0], v0[0])


@pytest.mark.parametrize("with_dones", [False, True])
def test_exploration_sequence_evaluate_equals_stepping(with_dones):
    net = _exp_net()
    t_len, n = 7, 3
    torch.manual_seed(2)
    obs = torch.randn(t_len, n, OBS_DIM)
    dones = torch.zeros(t_len, n, dtype=torch.bool)
    if with_dones:
        dones[1, 0] = dones[4, 2] = dones[5, 2] = True
    hidden = net.initial_hidden(n)
    *_, hidden = net.act(torch.randn(n, OBS_DIM), hidden)  # the rollout starts mid-episode
    h0 = hidden
    actions, log_probs, values = [], [], []
    for t in range(t_len):
        a, lp, v, hidden = net.act(obs[t], hidden)
        actions.append(a)
        log_probs.append(lp)
        values.append(v)
        hidden = net.reset_hidden(hidden, dones[t])
    lp_seq, ent_seq, v_seq, *_ = net.evaluate(obs, dones, torch.stack(actions), h0)
    mean, std, v_fwd = net(obs, dones, h0)
    assert mean.shape == std.shape == (t_len, n, A) and torch.allclose(std, torch.full_like(std, 0.3))
    assert torch.equal(v_fwd, v_seq)
    assert lp_seq.shape == ent_seq.shape == v_seq.shape == (t_len, n)
    assert torch.allclose(lp_seq, torch.stack(log_probs), atol=1e-5)
    assert torch.allclose(v_seq, torch.stack(values), atol=1e-5)


def test_exploration_gradients_flow_through_time():
    net = _exp_net()
    obs = torch.randn(5, 2, OBS_DIM, requires_grad=True)
    dones = torch.zeros(5, 2, dtype=torch.bool)
    _, _, v, *_ = net.evaluate(obs, dones, torch.zeros(5, 2, A), net.initial_hidden(2))
    v[-1].sum().backward()
    assert obs.grad[0].abs().sum() > 0  # the last value depends on the first observation


@pytest.mark.parametrize("recurrent", [False, True])
def test_evaluate_freeze_actor_leaves_actor_and_std_without_gradient(recurrent):
    if recurrent:
        net = _exp_net()
        obs, dones = torch.randn(4, N, OBS_DIM), torch.zeros(4, N, dtype=torch.bool)
        args = (obs, dones, torch.randn(4, N, A), net.initial_hidden(N))
    else:
        net = _task_net()
        args = (*_task_inputs(), torch.randn(N, A))
    terms = {}
    for freeze in (False, True):
        net.zero_grad()
        terms[freeze] = net.evaluate(*args, freeze_actor=freeze)
        log_prob, entropy, value, mean, std = terms[freeze]
        assert mean.shape == std.shape and std.shape[:-1] == log_prob.shape == entropy.shape == value.shape
        (log_prob.sum() + entropy.sum() + value.sum()).backward()
        grads = {n: p.grad for n, p in net.named_parameters()}
        actor_moved = any(g is not None and g.any() for n, g in grads.items() if n.startswith("actor."))
        std_moved = grads["log_std"] is not None and grads["log_std"].any()
        critic_moved = any(g is not None and g.any() for n, g in grads.items() if n.startswith("critic."))
        assert critic_moved and actor_moved != freeze and std_moved != freeze
    assert all(torch.equal(a, b) for a, b in zip(terms[False], terms[True]))  # same values either way


def _moved(net, prefix):
    return any(p.grad is not None and p.grad.any() for n, p in net.named_parameters() if n.startswith(prefix))


def test_estimated_variant_reads_its_own_estimate_which_ppo_does_not_train():
    net = _task_net(property_input="estimated")
    obs, props, goal = _task_inputs()
    assert not net.privileged and net.actor[0].in_features == HISTORY_LENGTH * OBS_DIM + P + 2
    assert net.history_estimate(obs).shape == (N, P)
    # the properties given are not read; the estimate is, detached
    assert torch.equal(net(obs, props, goal)[0], net(obs, -props, goal)[0])
    log_prob, entropy, value, *_ = net.evaluate(obs, props, goal, torch.randn(N, A))
    (log_prob.sum() + value.sum()).backward()
    assert _moved(net, "actor.") and _moved(net, "critic.") and not _moved(net, "estimator.")
    ppo = {id(p) for p in net.ppo_parameters()}
    assert not any(id(p) in ppo for p in net.estimator.parameters())
    assert len(ppo) == len(list(net.parameters())) - len(list(net.estimator.parameters()))
    action = net(obs, props, goal)[0]
    with torch.no_grad():  # another estimate, another action
        net.estimator[-1].bias.add_(1.0)
    assert not torch.allclose(net(obs, props, goal)[0], action)


def test_encoded_variant_trains_its_encoder_with_the_actor_not_the_critic():
    net = _task_net(property_input="encoded")
    obs, props, goal = _task_inputs()
    assert net.privileged and net.encode(props).shape == (N, LATENT_DIM)
    assert net.actor[0].in_features == HISTORY_LENGTH * OBS_DIM + LATENT_DIM + 2
    assert not torch.allclose(net(obs, props, goal)[2], net(obs, -props, goal)[2])
    _, _, value, mean, _ = net.evaluate(obs, props, goal, torch.randn(N, A))
    value.sum().backward()
    assert _moved(net, "critic.") and not _moved(net, "encoder.")
    net.zero_grad()
    mean.sum().backward()
    assert _moved(net, "encoder.")
    # behaviour cloning fits the mean's whole path: the encoder with the actor
    cloned = {id(p) for p in actor_parameters(net)}
    assert all(id(p) in cloned for p in net.encoder.parameters())
    assert not any(id(p) in cloned for p in net.critic.parameters())


class _Fixed(torch.nn.Module):
    def __init__(self, z):
        super().__init__()
        self.z = z

    def forward(self, x):
        return self.z


def test_adapted_variant_is_phase_one_acting_on_the_adaptation_modules_latent():
    base = _task_net(property_input="encoded", obs_std=torch.full((OBS_DIM,), 2.0))
    obs, props, goal = _task_inputs()
    adapted = base.adapted()
    assert adapted.hparams == {**base.hparams, "property_input": "adapted"} and not adapted.privileged
    assert not hasattr(adapted, "encoder") and adapted.history_estimate(obs).shape == (N, LATENT_DIM)
    assert torch.equal(adapted.obs_norm.std, base.obs_norm.std)
    # with the encoder's latent as the adaptation module's output, it acts as phase 1 did
    with torch.no_grad():
        adapted.adaptation = _Fixed(base.encode(props))
        assert torch.allclose(adapted(obs, -props, goal)[0], base(obs, props, goal)[0])
    with pytest.raises(ValueError, match="encoded"):
        _task_net().adapted()
    with pytest.raises(ValueError, match="computes nothing"):
        _task_net().history_estimate(obs)


def test_fit_history_module_lowers_the_regression_error():
    net = _task_net(property_input="estimated")
    torch.manual_seed(1)
    stack = torch.randn(256, HISTORY_LENGTH, OBS_DIM)
    targets = torch.tanh(stack[:, 0, :1].expand(256, P))  # a function of the newest state
    opt = torch.optim.Adam(net.estimator.parameters(), lr=1e-3)
    actor = [p.clone() for p in net.actor.parameters()]
    with torch.no_grad():
        untrained = ((net.history_estimate(stack) - targets) ** 2).mean().item()
    before, after = fit_history_module(net, stack, targets, opt, 20, 64, torch.Generator().manual_seed(0))
    assert before == pytest.approx(untrained, rel=1e-5) and after < 0.2 * before
    assert all(torch.equal(a, b) for a, b in zip(actor, net.actor.parameters()))


def test_recurrent_task_policy_reads_the_newest_observation_and_the_goal_normalised():
    from drake_pns.bundle import make_task_policy

    torch.manual_seed(0)
    net = make_task_policy("striking", property_input="none", recurrent=True)
    stacked = make_task_policy("striking", property_input="none")
    assert net.recurrent and not stacked.recurrent and not net.privileged
    assert net.actor.lstm.input_size == OBS_DIM + 2 and net.hparams["recurrent"]
    # its normalisation is the stacked policy's: the observation's, then the goal's
    assert torch.equal(net.obs_norm.mean, torch.cat([stacked.obs_norm.mean, stacked.goal_norm.mean]))
    assert torch.equal(net.obs_norm.std, torch.cat([stacked.obs_norm.std, stacked.goal_norm.std]))
    obs, goal = torch.randn(N, OBS_DIM), torch.randn(N, 2)
    x = net.inputs(obs, goal)
    action, log_prob, value, hidden = net.act(x, net.initial_hidden(N))
    assert action.shape == (N, A) and value.shape == (N,) and len(hidden) == 4
    other_goal, _, _, _ = net.act(net.inputs(obs, goal + 1.0), net.initial_hidden(N), deterministic=True)
    assert not torch.allclose(other_goal, net.act(x, net.initial_hidden(N), deterministic=True)[0])
    assert len(net.ppo_parameters()) == len(list(net.parameters()))
    with pytest.raises(ValueError, match="no property"):
        make_task_policy("striking", recurrent=True)


def test_clone_recurrent_actor_learns_what_only_memory_tells():
    """The action is the previous observation (dim 0; 0 at an episode's start), which the actor
    sees only through its memory; at a chunk's first step that memory is the one carried from
    the chunk before."""
    torch.manual_seed(0)
    net = ExplorationPolicyNet(obs_dim=3, action_dim=A, init_std=0.3)
    T, n = 24, 30
    torch.manual_seed(3)
    obs = torch.randn(T, n, 3)
    dones = torch.zeros(T, n, dtype=torch.bool)
    dones[11] = True  # a second episode from t = 12
    previous = torch.cat([torch.zeros(1, n, 1), obs[:-1, :, :1]])
    previous[12] = 0.0
    data = {"obs": obs, "dones": dones, "actions": previous.expand(T, n, A).clone()}
    train, held_out = clone_recurrent_actor(net, data, 20, 64, 8, torch.Generator().manual_seed(0))
    with torch.no_grad():
        err = ((net(obs, dones, net.initial_hidden(n))[0] - data["actions"]) ** 2).mean(dim=(1, 2))
    # the targets' variance is 1 (0 at the episode starts)
    assert train < 0.05 and held_out < 0.05 and err[[8, 16]].max() < 0.05
