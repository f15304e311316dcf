import pytest
import torch

from drake_pns.learning.ppo import PPOConfig, compute_gae, ppo_update


def test_gae_on_three_steps_by_hand():
    g, lam = 0.9, 0.5
    r = torch.tensor([[1.0], [0.0], [2.0]])
    v = torch.tensor([[0.5], [0.4], [0.3]])
    done = torch.tensor([[False], [False], [True]])
    tout = torch.zeros_like(done)
    adv, ret = compute_gae(r, v, done, tout, torch.tensor([9.0]), g, lam)
    d2 = 2.0 - 0.3  # terminal: no bootstrap from last_values
    d1 = 0.0 + g * 0.3 - 0.4
    d0 = 1.0 + g * 0.4 - 0.5
    a2, a1 = d2, d1 + g * lam * d2
    a0 = d0 + g * lam * a1
    torch.testing.assert_close(adv[:, 0], torch.tensor([a0, a1, a2]))
    torch.testing.assert_close(ret, adv + v)


def test_time_out_bootstraps_with_the_state_value():
    r = torch.tensor([[1.0]])
    v = torch.tensor([[2.0]])
    adv, _ = compute_gae(r, v, torch.tensor([[True]]), torch.tensor([[True]]), torch.tensor([0.0]), 0.9, 1.0)
    # reward becomes 1 + 0.9 * 2; no bootstrap through the done: advantage = 2.8 - 2
    torch.testing.assert_close(adv, torch.tensor([[0.8]]))


def test_ppo_update_moves_the_policy_towards_advantageous_actions():
    torch.manual_seed(0)
    mu = torch.nn.Parameter(torch.zeros(1))
    log_std = torch.nn.Parameter(torch.zeros(1))
    S = 512
    actions = torch.randn(S, 1)
    adv = actions[:, 0].clone()  # larger actions were better
    with torch.no_grad():
        dist = torch.distributions.Normal(mu, log_std.exp())
        old_lp = dist.log_prob(actions).sum(-1)
    batch = {
        "actions": actions,
        "log_prob": old_lp,
        "values": torch.zeros(S),
        "returns": torch.zeros(S),
        "advantages": adv,
        "mean": torch.zeros(S, 1),
        "std": torch.ones(S, 1),
    }

    def evaluate(idx):
        d = torch.distributions.Normal(mu.expand(len(idx), 1), log_std.exp().expand(len(idx), 1))
        return d.log_prob(actions[idx]).sum(-1), d.entropy().sum(-1), torch.zeros(len(idx)), d.mean, d.stddev

    opt = torch.optim.Adam([mu, log_std], lr=1e-2)
    stats = ppo_update(evaluate, [mu, log_std], opt, batch, PPOConfig(minibatch_size=128, num_epochs=4))
    assert mu.item() > 0.02
    assert stats["kl"] >= 0.0 and 1e-5 <= stats["learning_rate"] <= 1e-2


def test_value_loss_clipped_or_plain():
    # Returns of 10 from an old value of 0: the clipped loss keeps the larger of the raw and the
    # clipped error (the value may gain at most `clip` = 0.2 on the old one); the plain loss is
    # the raw squared error. One minibatch, one epoch, a value head that is a free parameter.
    S = 8
    for clip_value_loss, expected in ((True, (10.0 - 0.2) ** 2), (False, (10.0 - 1.0) ** 2)):
        v = torch.nn.Parameter(torch.ones(1))
        batch = {
            "actions": torch.zeros(S, 1),
            "log_prob": torch.zeros(S),
            "values": torch.zeros(S),
            "returns": torch.full((S,), 10.0),
            "advantages": torch.arange(S, dtype=torch.float32),
            "mean": torch.zeros(S, 1),
            "std": torch.ones(S, 1),
        }

        def evaluate(idx, v=v):
            n = len(idx)
            return torch.zeros(n), torch.zeros(n), v.expand(n), torch.zeros(n, 1), torch.ones(n, 1)

        stats = ppo_update(
            evaluate,
            [v],
            torch.optim.SGD([v], lr=0.0),
            batch,
            PPOConfig(minibatch_size=S, num_epochs=1, clip_value_loss=clip_value_loss),
        )
        assert stats["value"] == pytest.approx(expected)


def test_a_critic_only_update_leaves_the_adaptive_rate_as_it_is():
    # the actor frozen: the KL is 0, and the adaptive rule alone would raise the rate x 1.5 per
    # epoch up to max_learning_rate, which the first update that moves the actor then uses
    value = torch.nn.Parameter(torch.zeros(1))
    S = 64
    batch = {
        "actions": torch.zeros(S, 1),
        "log_prob": torch.zeros(S),
        "values": torch.zeros(S),
        "returns": torch.ones(S),
        "advantages": torch.randn(S, generator=torch.Generator().manual_seed(0)),
        "mean": torch.zeros(S, 1),
        "std": torch.ones(S, 1),
    }

    def evaluate(idx):
        n = len(idx)
        v = value.expand(n)
        return torch.zeros(n), torch.zeros(n), v, torch.zeros(n, 1), torch.ones(n, 1)

    cfg = PPOConfig(learning_rate=3e-4, max_learning_rate=1e-3, minibatch_size=32, num_epochs=4)
    for adapt, expected in ((False, 3e-4), (True, 1e-3)):
        opt = torch.optim.Adam([value], lr=cfg.learning_rate)
        stats = ppo_update(evaluate, [value], opt, batch, cfg, adapt_rate=adapt)
        assert stats["learning_rate"] == pytest.approx(expected)
        assert opt.param_groups[0]["lr"] == pytest.approx(expected)


def _one_parameter_batch(S=512, seed=0):
    gen = torch.Generator().manual_seed(seed)
    actions = torch.randn(S, 1, generator=gen)
    return {
        "actions": actions,
        "log_prob": torch.distributions.Normal(0.0, 1.0).log_prob(actions).sum(-1),
        "values": torch.zeros(S),
        "returns": torch.zeros(S),
        "advantages": actions[:, 0].clone(),  # larger actions were better
        "mean": torch.zeros(S, 1),
        "std": torch.ones(S, 1),
    }


def test_the_anchor_term_holds_the_policy_near_its_anchor():
    # The same advantages (larger actions better) with and without a KL pull towards an anchor
    # at 0: the anchored mean moves less, and the reported anchor KL (the mean over the
    # minibatches, std fixed at 1: mu^2 / 2 at each) is of the size the final mean gives.
    moved = {}
    for coef in (0.0, 5.0):
        mu = torch.nn.Parameter(torch.zeros(1))
        batch = _one_parameter_batch()
        if coef:
            batch |= {"anchor_mean": torch.zeros(512, 1), "anchor_std": torch.ones(512, 1)}

        def evaluate(idx, mu=mu, actions=batch["actions"]):
            d = torch.distributions.Normal(mu.expand(len(idx), 1), torch.ones(len(idx), 1))
            return (
                d.log_prob(actions[idx]).sum(-1),
                d.entropy().sum(-1),
                torch.zeros(len(idx)),
                d.mean,
                d.stddev,
            )

        cfg = PPOConfig(minibatch_size=128, num_epochs=8, desired_kl=0.0, anchor_kl_coef=coef)
        stats = ppo_update(evaluate, [mu], torch.optim.Adam([mu], lr=2e-2), batch, cfg)
        moved[coef] = mu.item()
        if coef:
            assert 0.0 < stats["anchor_kl"] < moved[coef] ** 2
        else:
            assert "anchor_kl" not in stats
    assert moved[0.0] > 0.1
    assert 0.0 < moved[5.0] < 0.5 * moved[0.0]


def test_an_anchor_coefficient_needs_the_anchor_in_the_batch():
    mu = torch.nn.Parameter(torch.zeros(1))

    def evaluate(idx):
        n = len(idx)
        return torch.zeros(n), torch.zeros(n), torch.zeros(n), mu.expand(n, 1), torch.ones(n, 1)

    with pytest.raises(ValueError, match="anchor_mean"):
        ppo_update(
            evaluate, [mu], torch.optim.Adam([mu]), _one_parameter_batch(), PPOConfig(anchor_kl_coef=1.0)
        )
    with pytest.raises(ValueError, match="anchor_kl_coef"):
        PPOConfig(anchor_kl_coef=-1.0)
