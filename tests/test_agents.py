"""The maths of the SAC core and CPRL: distributions, bounds, losses, duals, gradient paths."""

import math

import pytest
import torch

from cprl.agents.sac import Batch
from cprl.config import make_config
from cprl.networks import (
    BilinearScore,
    EnsembleMLP,
    GaussianEncoder,
    LatentModel,
    SquashedGaussianPolicy,
    bounded_gaussian,
    gaussian_kl,
    info_nce,
)
from cprl.registry import get
from cprl.rng import SeedStreams

CPU = torch.device("cpu")
OBS, ACT = 5, 2


def make_agent(algo="cprl", seeds=(0,), **overrides):
    overrides.setdefault("hidden_size", 32)
    cfg = make_config(algo, "Pendulum-v1", seeds[0], 1000, overrides, check_env=False)
    return get(algo)(cfg, OBS, ACT, list(seeds), CPU)


def random_batch(k=1, b=16, seed=0):
    g = torch.Generator().manual_seed(seed)
    return Batch.from_parts(torch.randn(k, b, OBS, generator=g),
                            torch.rand(k, b, ACT, generator=g) * 2 - 1,
                            torch.randn(k, b, generator=g),
                            (torch.rand(k, b, generator=g) < 0.2).float(),
                            torch.randn(k, b, OBS, generator=g))


# ----- distributions: shapes and bounds -----

def test_bounded_gaussian_respects_table_d1_bounds():
    raw = torch.cat([torch.linspace(-1e4, 1e4, 101).unsqueeze(-1).expand(101, 3),
                     torch.linspace(-1e4, 1e4, 101).unsqueeze(-1).expand(101, 3)], -1)
    mean, std = bounded_gaussian(raw, 30.0, 0.1, 10.0)
    assert mean.shape == std.shape == (101, 3)
    assert mean.abs().max() <= 30.0
    assert std.min() >= 0.1 and std.max() <= 10.0
    # softplus-like away from the bounds: std(0) = 0.1 + 9.9 tanh(log 2 / 9.9)
    _, std0 = bounded_gaussian(torch.zeros(1, 2), 30.0, 0.1, 10.0)
    assert std0.item() == pytest.approx(0.1 + 9.9 * math.tanh(math.log(2) / 9.9), rel=1e-6)


def test_encoder_model_shapes_and_bounds():
    g = torch.Generator().manual_seed(0)
    enc = GaussianEncoder(3, OBS, 10, 32, 30.0, 0.1, 10.0)
    model = LatentModel(3, 10, ACT, 32, 30.0, 0.1, 10.0)
    for m in range(3):
        enc.reset_member(m, g)
        model.reset_member(m, g)
    mean, std = enc(1e3 * torch.randn(3, 7, OBS))
    assert mean.shape == std.shape == (3, 7, 10)
    assert mean.abs().max() <= 30 and std.min() >= 0.1 and std.max() <= 10
    z = torch.randn(3, 7, 10)
    pred_mean, pred_std = model(z, torch.rand(3, 7, ACT))
    # zero-initialized last layer: q starts as the identity map plus a constant std
    torch.testing.assert_close(pred_mean, z)
    assert torch.allclose(pred_std, pred_std.flatten()[0].expand_as(pred_std))


def test_policy_log_prob_matches_torch_distributions_and_clipped_std():
    g = torch.Generator().manual_seed(1)
    pi = SquashedGaussianPolicy(1, OBS, ACT, 32, -5.0, 2.0)
    pi.reset_member(0, g)
    x = torch.randn(1, 64, OBS, generator=g)
    noise = torch.randn(1, 64, ACT, generator=g)
    action, log_prob = pi.sample(x, noise)
    assert action.shape == (1, 64, ACT) and log_prob.shape == (1, 64)
    assert action.abs().max() < 1.0
    mean, log_std = pi(x)
    dist = torch.distributions.TransformedDistribution(
        torch.distributions.Normal(mean, log_std.exp()),
        [torch.distributions.TanhTransform(cache_size=1)])
    torch.testing.assert_close(log_prob, dist.log_prob(action).sum(-1), rtol=1e-4, atol=1e-4)
    _, log_std_far = pi(1e4 * x)
    assert log_std_far.min() >= -5.0 and log_std_far.max() <= 2.0


# ----- the two bounds -----

def test_gaussian_kl_matches_monte_carlo():
    g = torch.Generator().manual_seed(2)
    mp, sp = torch.randn(4, generator=g), torch.rand(4, generator=g) + 0.3
    mq, sq = torch.randn(4, generator=g), torch.rand(4, generator=g) + 0.3
    p, q = torch.distributions.Normal(mp, sp), torch.distributions.Normal(mq, sq)
    samples = p.sample((400_000,))
    mc = (p.log_prob(samples) - q.log_prob(samples)).sum(-1).mean()
    analytic = gaussian_kl(mp, sp, mq, sq)
    assert analytic.item() == pytest.approx(mc.item(), rel=0.02, abs=0.01)
    assert gaussian_kl(mp, sp, mp, sp).item() == pytest.approx(0.0, abs=1e-6)


def test_info_nce_hand_computation():
    logits = torch.tensor([[[2.0, 0.0, 1.0], [0.5, 0.5, 0.0], [-1.0, 3.0, 0.0]]])
    expected = [2.0 - math.log(math.exp(2) + 1 + math.e),
                0.5 - math.log(2 * math.exp(0.5) + 1),
                0.0 - math.log(math.exp(-1) + math.exp(3) + 1)]
    torch.testing.assert_close(info_nce(logits), torch.tensor([expected]))


def test_info_nce_is_nonpositive_and_minus_log_b_at_chance():
    b = 256
    score = BilinearScore(1, 10, ACT)
    z, a, zn = torch.randn(1, b, 10), torch.rand(1, b, ACT), torch.randn(1, b, 10)
    with torch.no_grad():
        score.weight.zero_()  # a score that ignores its inputs: exact chance
    assert info_nce(score(z, a, zn)).mean().item() == pytest.approx(-math.log(b), abs=1e-5)
    score.reset_member(0, torch.Generator().manual_seed(3))
    assert (info_nce(score(z, a, zn)) <= 0).all()
    # A small random score carries no information about which z' belongs to which anchor.
    with torch.no_grad():
        score.weight.mul_(0.01)
    nce = info_nce(score(z, a, zn))
    assert (nce <= 0).all()
    assert nce.mean().item() == pytest.approx(-math.log(b), abs=0.05)


def test_bilinear_score_is_z_next_w_z_a():
    score = BilinearScore(1, 3, 1)
    score.reset_member(0, torch.Generator().manual_seed(4))
    z, a, zn = torch.randn(1, 4, 3), torch.randn(1, 4, 1), torch.randn(1, 4, 3)
    w = score.weight[0]  # (dz + da) x dz
    logits = score(z, a, zn)
    i, j = 1, 2
    by_hand = zn[0, j] @ (w.t() @ torch.cat([z[0, i], a[0, i]]))
    assert logits[0, i, j].item() == pytest.approx(by_hand.item(), rel=1e-5)


# ----- reward (B11) and the dual updates (C7-C8) -----

def test_cprl_reward_is_eq_b11():
    agent = make_agent("cprl")
    with torch.no_grad():
        agent.log_alpha.fill_(math.log(0.5))
        agent.log_beta.fill_(math.log(2.0))
    batch = random_batch()
    rep = agent.represent(batch, SeedStreams([0], CPU))
    reward = agent.shaped_reward(batch, rep)
    expected = 0.1 * (batch.reward - 0.5 * 2.0 * rep.terms["kl"] + 0.5 * rep.terms["nce"])
    torch.testing.assert_close(reward, expected.detach())
    assert not reward.requires_grad


def test_sac_reward_is_scaled_env_reward():
    agent = make_agent("sac")
    batch = random_batch()
    torch.testing.assert_close(agent.shaped_reward(batch, agent.represent(batch, None)),
                               0.1 * batch.reward)


@pytest.mark.parametrize("nce_value, alpha_rises", [(-3.0, True), (-0.5, False)])
def test_alpha_rises_when_nce_below_i_m(nce_value, alpha_rises):
    agent = make_agent("cprl", dual_init=1e-2)
    rep = agent.represent(random_batch(), SeedStreams([0], CPU))
    rep.terms["nce"] = torch.full_like(rep.terms["nce"], nce_value)  # I_m = -1.4
    before = agent.log_alpha.item()
    agent.actor_optim.zero_grad()
    agent.dual_loss(rep).sum().backward()
    agent.actor_optim.step()
    assert (agent.log_alpha.item() > before) == alpha_rises


@pytest.mark.parametrize("kl_value, beta_rises", [(8.0, True), (2.0, False)])
def test_beta_rises_when_kl_above_minus_i_n(kl_value, beta_rises):
    agent = make_agent("cprl", dual_init=1e-2)
    rep = agent.represent(random_batch(), SeedStreams([0], CPU))
    rep.terms["kl"] = torch.full_like(rep.terms["kl"], kl_value)  # I_n = -5: KL <= 5
    before = agent.log_beta.item()
    agent.actor_optim.zero_grad()
    agent.dual_loss(rep).sum().backward()
    agent.actor_optim.step()
    assert (agent.log_beta.item() > before) == beta_rises


def test_duals_start_at_1e_6_and_stay_clipped():
    agent = make_agent("cprl")
    assert agent.log_alpha.exp().item() == pytest.approx(1e-6)
    with torch.no_grad():
        agent.log_alpha.fill_(100.0)
        agent.log_beta.fill_(-100.0)
    agent.clamp_duals()
    assert agent.log_alpha.exp().item() == pytest.approx(1e6, rel=1e-5)
    assert agent.log_beta.exp().item() == pytest.approx(1e-6, rel=1e-5)


def test_cprl_update_logs_signed_bounds():
    agent = make_agent("cprl")
    metrics = agent.update(random_batch(b=32), SeedStreams([0], CPU))
    assert set(metrics) == {"critic_loss", "actor_loss", "entropy_coef", "kl", "nce", "alpha",
                            "beta"}
    assert metrics["kl"].item() >= 0 and metrics["nce"].item() <= 0


# ----- gradient paths -----

def grads_of(module):
    return {n: p.grad for n, p in module.named_parameters()}


def touched(module):
    return {n for n, g in grads_of(module).items() if g is not None and g.abs().sum() > 0}


def run_losses(agent, batch):
    """The critic loss and the C5 loss as the update builds them, backward one at a time."""
    streams = SeedStreams([0], CPU)
    rep = agent.represent(batch, streams)
    next_action, next_log_prob = agent.policy.sample(rep.next_policy_input,
                                                     streams.normal(batch.obs.shape[1], ACT))
    with torch.no_grad():
        q_next = agent.critic_target(batch.next_obs, next_action).min(1).values
        target = agent.shaped_reward(batch, rep) + 0.99 * (1 - batch.terminated) * q_next
    critic_loss = (agent.critic(batch.obs, batch.action) - target.unsqueeze(1)).pow(2).mean()
    q_pi = agent.critic(batch.next_obs, next_action, frozen=True).min(1).values
    actor_loss = (next_log_prob - q_pi).mean() + agent.representation_loss(rep).sum()
    return critic_loss, actor_loss


def test_critic_loss_touches_only_critics():
    agent = make_agent("cprl")
    critic_loss, _ = run_losses(agent, random_batch())
    agent.zero_grad(set_to_none=True)
    critic_loss.backward(retain_graph=True)
    assert touched(agent.critic)
    for name in ("policy", "encoder", "model", "score", "critic_target"):
        assert not touched(getattr(agent, name)), name
    assert agent.log_alpha.grad is None and agent.log_beta.grad is None


def test_c5_loss_touches_policy_encoder_model_score_not_critics():
    agent = make_agent("cprl", dual_init=0.5)  # non-negligible alpha, beta
    _, actor_loss = run_losses(agent, random_batch())
    agent.zero_grad(set_to_none=True)
    actor_loss.backward()
    for name in ("policy", "encoder", "model", "score"):
        assert touched(getattr(agent, name)), name
    assert all(g is None for g in grads_of(agent.critic).values())
    assert all(g is None for g in grads_of(agent.critic_target).values())


@pytest.mark.parametrize("option", [False, True])
def test_model_input_gradient_reaches_encoder_only_when_enabled(option):
    agent = make_agent("cprl", model_input_grad=option)
    batch = random_batch()
    streams = SeedStreams([0], CPU)
    rep = agent.represent(batch, streams)
    agent.zero_grad(set_to_none=True)
    # The KL's gradient w.r.t. the encoder through f(.|s') is always there; isolate the path
    # through q's input by differentiating the model's prediction alone.
    z, _, _, _ = agent.encode_pair(batch, streams)
    pred_mean, _ = agent.model(z if option else z.detach(), batch.action)
    pred_mean.sum().backward()
    assert bool(touched(agent.encoder)) == option
    assert rep.terms["kl"].requires_grad


# ----- the hand-written MLP backward against autograd -----

def _mlp_pair(members=3, zero_last=False, out=4):
    torch.manual_seed(0)
    net = EnsembleMLP(members, 7, out, 16, zero_last=zero_last).double()
    for m in range(members):
        net.reset_member(m, torch.Generator().manual_seed(m))
    return net


# out 1: a 1-wide last layer (the critic's) runs elementwise, not as a matmul (_affine)
@pytest.mark.parametrize("out", [4, 1])
@pytest.mark.parametrize("members", [1, 3])
@pytest.mark.parametrize("input_grad", [False, True])
def test_mlp_backward_matches_autograd(input_grad, members, out):
    net = _mlp_pair(members, out=out)
    x = torch.randn(members, 9, 7, dtype=torch.float64, requires_grad=input_grad)
    upstream = torch.randn(members, 9, out, dtype=torch.float64)
    params = list(net.parameters())
    ours = torch.autograd.grad((net(x) * upstream).sum(), params + ([x] if input_grad else []))
    ref = torch.autograd.grad((net.forward_reference(x) * upstream).sum(),
                              params + ([x] if input_grad else []))
    assert len(ours) == len(ref)
    for a, b in zip(ours, ref, strict=True):
        torch.testing.assert_close(a, b)
    torch.testing.assert_close(net(x), net.forward_reference(x))


@pytest.mark.parametrize("out", [4, 1])
def test_no_grad_mlp_path_agrees_with_the_autograd_path_within_ulps(out):
    """Acting and the critic target run the MLP under no_grad, without the autograd node.

    The two paths are different kernels (baddbmm with the bias inside the matmul, against bmm
    then + bias), and a CPU may round them differently: an AMD EPYC (AVX2) differs in the last
    bit where a Xeon (AVX-512) does not. So what must hold everywhere is agreement within a few
    float64 ulps of the output's scale. Bit equality is needed only where one path is run twice
    (cprl-eval against the run's own evaluation: tests/test_eval_cli.py)."""
    net = _mlp_pair(members=2, out=out)
    x = torch.randn(2, 9, 7, dtype=torch.float64)
    with torch.no_grad():
        acting = net(x)
        reference = net.forward_reference(x)
    assert not acting.requires_grad
    ulp = torch.finfo(torch.float64).eps
    torch.testing.assert_close(acting, reference, rtol=4 * ulp,
                               atol=4 * ulp * reference.abs().max().item())


def test_acting_draws_the_action_that_sample_draws():
    g = torch.Generator().manual_seed(3)
    pi = SquashedGaussianPolicy(2, OBS, ACT, 32, -5.0, 2.0)
    for member in range(2):
        pi.reset_member(member, g)
    x, noise = torch.randn(2, 16, OBS, generator=g), torch.randn(2, 16, ACT, generator=g)
    with torch.no_grad():
        action, _ = pi.sample(x, noise)
        acting = pi.sample_action(x, noise)
    assert torch.equal(acting, action)


@pytest.mark.parametrize("out", [4, 1])
def test_mlp_gradcheck(out):
    net = _mlp_pair(members=2, out=out)
    x = torch.randn(2, 5, 7, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda inp, *p: net(inp), (x, *net.parameters()))


@pytest.mark.parametrize("out", [4, 1])
def test_frozen_mlp_gives_input_gradient_and_no_weight_gradient(out):
    net = _mlp_pair(out=out)
    x = torch.randn(3, 9, 7, dtype=torch.float64, requires_grad=True)
    net(x, frozen=True).sum().backward()
    assert all(p.grad is None for p in net.parameters())
    (ref,) = torch.autograd.grad(net.forward_reference(x).sum(), [x])
    torch.testing.assert_close(x.grad, ref)


@pytest.mark.parametrize("algo", ["sac", "cprl", "rpc", "vib", "lzsac", "non_infonce",
                                  "non_cp"])
def test_dual_losses_touch_only_their_multipliers(algo):
    """The actor, temperature and dual losses share one backward, which is only the same as
    separate optimizers if each dual loss treats every network as a constant."""
    agent = make_agent(algo, dual_init=0.5)
    batch = random_batch()
    rep = agent.represent(batch, SeedStreams([0], CPU))
    loss = agent.dual_loss(rep)
    if not torch.is_tensor(loss):  # methods without multipliers
        assert not agent.dual_parameters()
        return
    agent.zero_grad(set_to_none=True)
    loss.sum().backward()
    duals = {id(p) for p in agent.dual_parameters()}
    for name, p in agent.named_parameters():
        if id(p) not in duals:
            assert p.grad is None, name
    assert all(p.grad is not None for p in agent.dual_parameters())


@pytest.mark.parametrize("target_entropy, rises", [(100.0, True), (-100.0, False)])
def test_temperature_rises_while_entropy_is_below_target(target_entropy, rises):
    """SAC's temperature loss L(eps) = -eps (log pi + H_target): eps grows while the
    entropy -log pi is below H_target."""
    agent = make_agent("sac", target_entropy=target_entropy)
    before = agent.log_temperature.item()
    agent.update(random_batch(b=32), SeedStreams([0], CPU))
    assert (agent.log_temperature.item() > before) == rises


def test_one_actor_step_moves_temperature_and_duals_by_their_own_rates():
    """The actor, temperature and multipliers share one Adam; each group keeps its own
    learning rate. Adam's first step is lr * sign(grad), so each moves by exactly its lr."""
    # dual_init 0.5: gradients far above Adam's eps, so the first step is lr * sign(grad).
    agent = make_agent("cprl", temperature_lr=1e-2, dual_lr=1e-3, actor_lr=1e-4, dual_init=0.5)
    temp0, alpha0, beta0 = (agent.log_temperature.item(), agent.log_alpha.item(),
                            agent.log_beta.item())
    policy0 = [p.clone() for p in agent.policy.parameters()]
    agent.update(random_batch(b=32), SeedStreams([0], CPU))
    assert abs(agent.log_temperature.item() - temp0) == pytest.approx(1e-2, rel=1e-3)
    assert abs(agent.log_alpha.item() - alpha0) == pytest.approx(1e-3, rel=1e-3)
    assert abs(agent.log_beta.item() - beta0) == pytest.approx(1e-3, rel=1e-3)
    moved = max((p1 - p0).abs().max().item()
                for p0, p1 in zip(policy0, agent.policy.parameters(), strict=True))
    assert moved == pytest.approx(1e-4, rel=1e-2)


def test_target_critic_follows_by_tau_after_the_critic_step():
    """Eq. C6: target <- target + tau (critic - target), with the critic after its step."""
    agent = make_agent("cprl")
    target_before = [p.clone() for p in agent.critic_target.parameters()]
    critic_before = [p.clone() for p in agent.critic.parameters()]
    agent.update(random_batch(b=32), SeedStreams([0], CPU))
    for t0, c0, t1, c1 in zip(target_before, critic_before, agent.critic_target.parameters(),
                              agent.critic.parameters(), strict=True):
        assert not torch.equal(c0, c1)  # the critic did step
        torch.testing.assert_close(t1, t0 + 0.005 * (c1 - t0))
