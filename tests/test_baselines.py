"""The baselines and ablations of SPEC section 3 (rpc, vib, lzsac, non_infonce, non_cp, sac):
the registry, each method's defining property, its gradient paths, its train-log columns,
LZ-SAC's replay windows, and (slow) learning InvertedPendulum-v5."""

import bz2
import csv
import math
import zlib

import lz4.frame
import numpy as np
import pytest
import torch

from cprl import registry
from cprl.buffer import ReplayBuffer
from cprl.config import KEYS, ConfigError, make_config
from cprl.logger import TRAIN_COLUMNS
from cprl.rng import SeedStreams
from cprl.train import train

CPU = torch.device("cpu")
OBS, ACT = 5, 2
NAMES = ("sac", "cprl", "rpc", "vib", "lzsac", "non_infonce", "non_cp")
INFO_COLUMNS = ("kl", "nce", "alpha", "beta")
SAC_CORE_KEYS = ("batch_size", "gamma", "tau", "reward_scale", "critic_lr", "actor_lr",
                 "temperature_lr", "hidden_size", "init_temperature", "target_entropy",
                 "log_std_min", "log_std_max", "buffer_size", "learning_starts")


def make_agent(algo, seeds=(0,), **overrides):
    overrides.setdefault("hidden_size", 32)
    cfg = make_config(algo, "Pendulum-v1", seeds[0], 1000, overrides, check_env=False)
    return registry.get(algo)(cfg, OBS, ACT, list(seeds), CPU)


def filled_buffer(n=300, capacity=1000, k=1, seed=0, max_episode=12):
    """A real ReplayBuffer after `n` env steps of random episodes of 1..max_episode steps,
    added exactly as the trainer adds them."""
    rng = np.random.default_rng(seed)
    buffer = ReplayBuffer(k, capacity, OBS, ACT, CPU)
    obs = rng.normal(size=(k, OBS)).astype(np.float32)
    t, length = 0, int(rng.integers(1, max_episode + 1))
    for _ in range(n):
        nxt = rng.normal(size=(k, OBS)).astype(np.float32)
        end = t == length - 1
        term = np.full(k, end and rng.random() < 0.5)
        buffer.add(obs, rng.uniform(-1, 1, (k, ACT)), rng.normal(size=k), term,
                   np.full(k, end) & ~term, nxt, np.full(k, t))
        obs = nxt
        t = 0 if end else t + 1
        if end:
            length = int(rng.integers(1, max_episode + 1))
    return buffer


def sample(agent, buffer, streams, b=32):
    """One training batch as the trainer builds it (with LZ-SAC's windows when asked)."""
    batch = buffer.sample(b, streams)
    if getattr(agent, "needs_action_history", False):
        batch.extras["action_history"] = buffer.action_history(batch.extras["slots"],
                                                               agent.history_window)
    return batch


def touched(params):
    return [p.grad is not None and bool(p.grad.abs().sum() > 0) for p in params]


def read_csv(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


# ----- the registry -----

def test_registry_has_exactly_the_spec_names():
    assert tuple(registry.ALGOS) == NAMES


@pytest.mark.parametrize("name", NAMES)
def test_each_method_declares_name_description_keys_and_logs(name):
    cls = registry.get(name)
    assert cls.name == name
    assert cls.description and "\n" not in cls.description
    assert set(cls.method_keys) <= set(KEYS), set(cls.method_keys) - set(KEYS)
    assert not set(cls.method_keys) & set(SAC_CORE_KEYS)
    assert set(cls.logs) <= set(INFO_COLUMNS)
    assert name in registry.describe() and cls.description in registry.describe()


def test_method_keys_name_what_each_method_reads():
    keys = {name: set(registry.get(name).method_keys) for name in NAMES}
    assert keys["sac"] == set()
    assert keys["lzsac"] == {"lz_quantization", "lz_window_min", "lz_window_max",
                             "lz_compressor", "lz_bonus"}
    assert "kl_constraint" in keys["rpc"] and "kl_constraint" in keys["vib"]
    assert "I_m" in keys["cprl"] and "I_m" not in keys["non_infonce"]
    assert "I_n" in keys["non_infonce"] and "I_n" not in keys["rpc"]
    assert "model_input_grad" not in keys["vib"]  # VIB has no model
    assert not {"I_m", "I_n", "kl_constraint", "dual_lr"} & keys["non_cp"]


def test_unknown_name_lists_the_known_ones():
    with pytest.raises(ConfigError) as err:
        registry.get("ppo")
    message = str(err.value)
    assert message.startswith("algo:") and all(name in message for name in NAMES)


@pytest.mark.parametrize("name", NAMES)
def test_update_returns_exactly_the_columns_the_method_logs(name):
    agent = make_agent(name)
    streams = SeedStreams([0], CPU)
    metrics = agent.update(sample(agent, filled_buffer(), streams), streams)
    assert set(metrics) == {"critic_loss", "actor_loss", "entropy_coef", *agent.logs}
    assert all(bool(torch.isfinite(v).all()) for v in metrics.values())


# ----- gradient paths, every method -----

@pytest.mark.parametrize("name", NAMES)
def test_each_loss_touches_only_its_own_parameters(name):
    agent = make_agent(name, dual_init=0.5)  # non-negligible multipliers
    streams = SeedStreams([0], CPU)
    batch = sample(agent, filled_buffer(), streams)
    rep = agent.represent(batch, streams)
    representation = list(agent.representation_parameters())
    duals = list(agent.dual_parameters())
    others = [p for p in agent.parameters()
              if all(p is not q for q in representation + duals)]

    reward = agent.shaped_reward(batch, rep)
    assert not reward.requires_grad  # the reward is a constant of the critic loss

    loss = agent.representation_loss(rep)
    if representation and name not in ("non_cp",):
        agent.zero_grad(set_to_none=True)
        loss.sum().backward(retain_graph=True)
        # encoder, model, score: each learns (the model's hidden layers only once its
        # zero-initialized last layer has moved)
        for module in {n.split(".")[0] for n, p in agent.named_parameters()
                       if any(p is q for q in representation)}:
            assert any(touched(list(getattr(agent, module).parameters()))), (name, module)
        assert not any(touched(others)) and not any(touched(duals))
    else:
        assert not torch.is_tensor(loss) or not loss.requires_grad

    dual = agent.dual_loss(rep)
    if duals:
        agent.zero_grad(set_to_none=True)
        dual.sum().backward()
        assert all(touched(duals)) and not any(touched(representation + others))
    else:
        assert not torch.is_tensor(dual)


@pytest.mark.parametrize("name", ["sac", "lzsac"])
def test_raw_state_methods_have_no_encoder(name):
    agent = make_agent(name)
    assert agent.policy_input_dim == OBS and not list(agent.representation_parameters())
    assert not hasattr(agent, "encoder") and not list(agent.dual_parameters())


# ----- rpc -----

def test_rpc_has_a_residual_model_and_no_score_parameters():
    agent = make_agent("rpc")
    prefixes = {n.split(".")[0] for n, _ in agent.named_parameters()}
    assert prefixes == {"critic", "critic_target", "policy", "encoder", "model",
                        "log_temperature", "log_lambda"}
    assert not hasattr(agent, "score") and not hasattr(agent, "log_alpha")
    # residual with a zero last layer: q starts as z' = z
    z = torch.randn(1, 8, agent.cfg.latent_dim)
    mean, _ = agent.model(z, torch.zeros(1, 8, ACT))
    torch.testing.assert_close(mean, z)


def test_rpc_reward_and_loss_carry_lambda_kl():
    agent = make_agent("rpc")
    with torch.no_grad():
        agent.log_lambda.fill_(math.log(3.0))
    streams = SeedStreams([0], CPU)
    batch = sample(agent, filled_buffer(), streams)
    rep = agent.represent(batch, streams)
    kl = rep.terms["kl"]
    assert kl.requires_grad and bool((kl >= 0).all())
    torch.testing.assert_close(agent.shaped_reward(batch, rep),
                               0.1 * (batch.reward - 3.0 * kl.detach()))
    torch.testing.assert_close(agent.representation_loss(rep), 3.0 * kl.mean(-1))


def test_rpc_kl_is_f_next_against_the_model_prediction():
    agent = make_agent("rpc")
    streams = SeedStreams([0], CPU)
    batch = sample(agent, filled_buffer(), streams)
    rep = agent.represent(batch, SeedStreams([0], CPU))
    z, _, next_mean, next_std = agent.encode_pair(batch, SeedStreams([0], CPU))
    pred_mean, pred_std = agent.model(z, batch.action)
    var_ratio = (next_std / pred_std) ** 2
    expected = 0.5 * (var_ratio + ((next_mean - pred_mean) / pred_std) ** 2 - 1
                      - var_ratio.log()).sum(-1)
    torch.testing.assert_close(rep.terms["kl"], expected)


def lambda_after_updates(algo, c, start=None, n=15):
    agent = make_agent(algo, kl_constraint=c, dual_lr=0.05)
    if start is not None:
        with torch.no_grad():
            agent.log_lambda.fill_(math.log(start))
    buffer, streams = filled_buffer(), SeedStreams([0], CPU)
    values = [agent.log_lambda.exp().item()]
    for _ in range(n):
        metrics = agent.update(sample(agent, buffer, streams), streams)
        values.append(agent.log_lambda.exp().item())
        assert metrics["beta"].item() == pytest.approx(values[-1])
    return values, metrics


@pytest.mark.parametrize("algo", ["rpc", "vib"])
def test_lambda_rises_while_kl_exceeds_its_constraint(algo):
    values, metrics = lambda_after_updates(algo, c=0.0)  # KL > 0 = c always
    assert values[0] == pytest.approx(1e-6)
    assert all(b > a for a, b in zip(values, values[1:], strict=False))
    assert metrics["kl"].item() > 0


@pytest.mark.parametrize("algo", ["rpc", "vib"])
def test_lambda_falls_while_kl_is_below_its_constraint_and_clamps(algo):
    values, metrics = lambda_after_updates(algo, c=1e4, start=1.0)
    assert metrics["kl"].item() < 1e4
    assert all(b < a for a, b in zip(values, values[1:], strict=False))
    values, _ = lambda_after_updates(algo, c=1e4)  # from 1e-6: clamped at dual_min
    assert values == pytest.approx([1e-6] * len(values), rel=1e-5)


@pytest.mark.parametrize("algo", ["rpc", "vib"])
def test_lambda_stays_inside_dual_bounds(algo):
    agent = make_agent(algo)
    with torch.no_grad():
        agent.log_lambda.fill_(50.0)
    agent.clamp_duals()
    assert agent.log_lambda.exp().item() == pytest.approx(1e6, rel=1e-5)


# ----- vib -----

def test_vib_reward_is_exactly_the_scaled_env_reward():
    agent = make_agent("vib")
    with torch.no_grad():
        agent.log_lambda.fill_(math.log(10.0))  # a large KL weight changes nothing here
    streams = SeedStreams([0], CPU)
    batch = sample(agent, filled_buffer(), streams)
    rep = agent.represent(batch, streams)
    assert bool((rep.terms["kl"] > 0).all())
    assert torch.equal(agent.shaped_reward(batch, rep), agent.cfg.reward_scale * batch.reward)


def test_vib_prior_has_no_parameters_and_kl_is_against_n01_on_next_states():
    agent = make_agent("vib")
    prefixes = {n.split(".")[0] for n, _ in agent.named_parameters()}
    assert prefixes == {"critic", "critic_target", "policy", "encoder", "log_temperature",
                        "log_lambda"}
    assert not hasattr(agent, "model") and not hasattr(agent, "score")
    assert len(agent.representation_parameters()) == len(list(agent.encoder.parameters()))
    streams = SeedStreams([0], CPU)
    batch = sample(agent, filled_buffer(), streams)
    rep = agent.represent(batch, streams)
    mean, std = agent.encoder(batch.next_obs)  # s', the states of the actor loss
    expected = 0.5 * (std ** 2 + mean ** 2 - 1 - (std ** 2).log()).sum(-1)
    torch.testing.assert_close(rep.terms["kl"], expected)
    # the prior does not depend on (z_t, a_t): changing a_t leaves KL unchanged
    batch.action.uniform_(-1, 1)
    torch.testing.assert_close(agent.represent(batch, SeedStreams([0], CPU)).terms["kl"],
                               expected)


def test_vib_actor_loss_carries_lambda_kl_and_trains_only_the_encoder():
    agent = make_agent("vib")
    with torch.no_grad():
        agent.log_lambda.fill_(math.log(2.0))
    streams = SeedStreams([0], CPU)
    batch = sample(agent, filled_buffer(), streams)
    rep = agent.represent(batch, streams)
    loss = agent.representation_loss(rep)
    torch.testing.assert_close(loss, 2.0 * rep.terms["kl"].mean(-1))
    agent.zero_grad(set_to_none=True)
    loss.sum().backward()
    assert all(touched(list(agent.encoder.parameters())))
    assert not any(touched(list(agent.policy.parameters()) + list(agent.critic.parameters())))


# ----- non_infonce -----

def test_non_infonce_has_no_score_and_alpha_is_one():
    agent = make_agent("non_infonce")
    assert agent.score is None and agent.log_alpha is None
    assert not any("score" in n or "alpha" in n for n, _ in agent.named_parameters())
    assert agent.dual_parameters() == [agent.log_beta]
    alpha, beta = agent.multipliers()
    assert torch.equal(alpha, torch.ones(1, 1))
    streams = SeedStreams([0], CPU)
    batch = sample(agent, filled_buffer(), streams)
    rep = agent.represent(batch, streams)
    assert set(rep.terms) == {"kl"}
    torch.testing.assert_close(agent.shaped_reward(batch, rep),
                               0.1 * (batch.reward - beta * rep.terms["kl"].detach()))
    metrics = agent.update(batch, streams)
    assert metrics["alpha"].item() == 1.0 and "nce" not in metrics


def test_non_infonce_beta_rises_while_kl_exceeds_minus_i_n():
    agent = make_agent("non_infonce", I_n=0.0, dual_lr=0.05)  # KL <= 0: always broken
    buffer, streams = filled_buffer(), SeedStreams([0], CPU)
    before = agent.log_beta.item()
    for _ in range(5):
        agent.update(sample(agent, buffer, streams), streams)
    assert agent.log_beta.item() > before


# ----- non_cp -----

def test_non_cp_has_no_information_terms_and_the_encoder_learns_from_the_actor_loss():
    agent = make_agent("non_cp")
    assert agent.logs == ()
    assert not list(agent.dual_parameters())
    assert not any(hasattr(agent, a) for a in ("model", "score", "log_alpha", "log_beta"))
    streams = SeedStreams([0], CPU)
    batch = sample(agent, filled_buffer(), streams)
    rep = agent.represent(batch, streams)
    assert rep.terms == {} and agent.representation_loss(rep) == 0.0
    assert agent.dual_loss(rep) == 0.0
    assert torch.equal(agent.shaped_reward(batch, rep), 0.1 * batch.reward)
    encoder_before = [p.clone() for p in agent.encoder.parameters()]
    metrics = agent.update(batch, streams)
    assert not set(metrics) & set(INFO_COLUMNS)
    assert all(not torch.equal(a, b) for a, b in zip(encoder_before, agent.encoder.parameters(),
                                                    strict=True))


# ----- lzsac: the bonus -----

RAW = 4 * ACT  # bytes of one raw float32 action: the "saved" bonus is RAW - extra bytes


def lz4_extra_bytes(history, action, q=100.0):
    """Written out: how many bytes LZ4 (frame) adds for `action` after `history`."""
    h = np.floor(np.asarray(history, np.float32) * np.float32(q)).astype(np.float32)
    a = np.floor(np.asarray(action, np.float32) * np.float32(q)).astype(np.float32)
    return (len(lz4.frame.compress(h.tobytes() + a.tobytes()))
            - len(lz4.frame.compress(h.tobytes())))


def bonus_of(agent, sequences, next_actions, windows=None):
    """The agent's bonus for histories given as lists of [n_i, act] arrays."""
    w = max(len(s) for s in sequences)
    act = len(next_actions[0])
    history = torch.zeros(1, len(sequences), w, act)
    for i, s in enumerate(sequences):
        history[0, i, w - len(s):] = torch.as_tensor(np.asarray(s, np.float32))
    length = torch.tensor([[len(s) for s in sequences]])
    windows = np.array([w]) if windows is None else np.asarray(windows)
    nxt = torch.as_tensor(np.asarray(next_actions, np.float32)).unsqueeze(0)
    return agent.compression_bonus(history, length, nxt, windows)[0]


def test_lz_bonus_prefers_constant_and_periodic_actions_to_random_ones():
    agent = make_agent("lzsac")
    rng = np.random.default_rng(0)
    n = 40
    constant = np.tile([0.3, -0.5], (n + 1, 1))
    periodic = np.array([[0.5, -0.2], [-0.7, 0.1], [0.05, 0.9]] * 14)[: n + 1]
    randoms = [rng.uniform(-1, 1, (n + 1, ACT)) for _ in range(20)]
    seqs = [constant, periodic, *randoms]
    bonus = bonus_of(agent, [s[:-1] for s in seqs], [s[-1] for s in seqs])
    assert bonus.shape == (len(seqs),) and bonus.dtype == np.float32
    assert bonus[0] > bonus[2:].max() and bonus[1] > bonus[2:].max()
    assert bonus[0] == RAW and bonus[1] == RAW  # a repeat costs LZ4 no extra byte here
    # A random action costs several of its 4 raw bytes per dim, so it saves few.
    assert bonus[2:].mean() < RAW - 4


def test_lz_bonus_matches_a_direct_lz4_computation():
    agent = make_agent("lzsac")
    rng = np.random.default_rng(1)
    seqs, nexts = [], []
    for i in range(30):
        n = int(rng.integers(1, 50))
        kind = i % 3
        if kind == 0:
            s = rng.uniform(-1, 1, (n, ACT))
        elif kind == 1:
            s = np.tile(rng.uniform(-1, 1, ACT), (n, 1))
        else:
            s = np.round(rng.uniform(-1, 1, (n, ACT)), 1)
        seqs.append(s)
        nexts.append(s[-1] if kind == 1 else rng.uniform(-1, 1, ACT))
    bonus = bonus_of(agent, seqs, nexts)
    expected = [RAW - lz4_extra_bytes(s, a) for s, a in zip(seqs, nexts, strict=True)]
    np.testing.assert_array_equal(bonus, np.asarray(expected, np.float32))


def test_official_lz_bonus_is_minus_the_extra_bytes_alone():
    """`lz_bonus: official` (simple_priors): b = -delta bytes, i.e. "saved" minus 4 dim(A)."""
    official, saved = make_agent("lzsac", lz_bonus="official"), make_agent("lzsac")
    rng = np.random.default_rng(4)
    seqs = [rng.uniform(-1, 1, (30, ACT)) for _ in range(6)] + [np.tile([0.4, 0.4], (30, 1))]
    nexts = [rng.uniform(-1, 1, ACT) for _ in range(6)] + [np.array([0.4, 0.4])]
    got = bonus_of(official, seqs, nexts)
    expected = [-lz4_extra_bytes(s, a) for s, a in zip(seqs, nexts, strict=True)]
    np.testing.assert_array_equal(got, np.asarray(expected, np.float32))
    np.testing.assert_array_equal(bonus_of(saved, seqs, nexts) - got, np.full(7, RAW, np.float32))


def test_lz_window_keeps_only_the_last_l_actions():
    agent = make_agent("lzsac")
    rng = np.random.default_rng(2)
    seqs = [rng.uniform(-1, 1, (40, ACT)) for _ in range(5)] + [rng.uniform(-1, 1, (2, ACT))]
    nexts = [rng.uniform(-1, 1, ACT) for _ in seqs]
    bonus = bonus_of(agent, seqs, nexts, windows=[7])
    expected = [RAW - lz4_extra_bytes(s[-7:], a) for s, a in zip(seqs, nexts, strict=True)]
    np.testing.assert_array_equal(bonus, np.asarray(expected, np.float32))


@pytest.mark.parametrize("name, compress", [("zlib", zlib.compress), ("bz2", bz2.compress)])
def test_lz_compressor_choice(name, compress):
    agent = make_agent("lzsac", lz_compressor=name)
    rng = np.random.default_rng(3)
    seqs = [rng.uniform(-1, 1, (20, ACT)), np.tile([0.1, 0.2], (20, 1))]
    nexts = [rng.uniform(-1, 1, ACT), np.array([0.1, 0.2])]
    bonus = bonus_of(agent, seqs, nexts)
    for s, a, got in zip(seqs, nexts, bonus, strict=True):
        h = np.floor(s.astype(np.float32) * np.float32(100)).astype(np.float32).tobytes()
        x = np.floor(a.astype(np.float32) * np.float32(100)).astype(np.float32).tobytes()
        assert got == RAW - (len(compress(h + x)) - len(compress(h)))


def test_lz_window_length_is_drawn_per_seed_from_its_own_stream():
    cfg = make_config("lzsac", "Pendulum-v1", 3, 1000, {"hidden_size": 32, "seeds": [3, 5]},
                      check_env=False)
    agent = registry.get("lzsac")(cfg, OBS, ACT, [3, 5], CPU)
    together = SeedStreams([3, 5], CPU)
    alone = [SeedStreams([3], CPU), SeedStreams([5], CPU)]
    draws = []
    for _ in range(200):
        both = agent.draw_windows(together)
        singles = [agent.draw_windows(s)[0] for s in alone]
        assert both.tolist() == singles
        draws.append(both)
    draws = np.concatenate(draws)
    assert draws.min() == 3 and draws.max() == 49  # uniform over 3..49, both ends reached


def test_lzsac_vectorized_seeds_match_separate_runs():
    """Two seeds in one agent update exactly as two single-seed agents: windows, bonus and
    all, each seed drawing from its own stream."""
    rng = np.random.default_rng(6)
    steps = [(rng.normal(size=(2, OBS)).astype(np.float32), rng.uniform(-1, 1, (2, ACT)),
              rng.normal(size=2), t % 9) for t in range(120)]

    def build(seeds, index):
        cfg = make_config("lzsac", "Pendulum-v1", seeds[0], 1000,
                          {"hidden_size": 32, "seeds": list(seeds)}, check_env=False)
        agent = registry.get("lzsac")(cfg, OBS, ACT, list(seeds), CPU)
        buffer = ReplayBuffer(len(seeds), 200, OBS, ACT, CPU)
        for obs, act, rew, t in steps:
            end = np.full(len(index), t == 8)
            buffer.add(obs[index], act[index], rew[index], end, np.zeros(len(index), bool),
                       obs[index], np.full(len(index), t))
        return agent, buffer, SeedStreams(list(seeds), CPU)

    together = build((10, 11), [0, 1])
    singles = [build((10,), [0]), build((11,), [1])]
    agent, buffer, streams = together
    metrics_all = [agent.update(sample(agent, buffer, streams), streams) for _ in range(3)]
    for member, (single, single_buffer, single_streams) in enumerate(singles):
        for step in range(3):
            metrics = single.update(sample(single, single_buffer, single_streams),
                                    single_streams)
            for name, value in metrics.items():
                torch.testing.assert_close(metrics_all[step][name][member:member + 1], value,
                                           rtol=1e-5, atol=1e-6, msg=name)


def test_lz_bonus_enters_target_and_actor_loss_without_gradient():
    agent = make_agent("lzsac")
    streams = SeedStreams([0], CPU)
    batch = sample(agent, filled_buffer(), streams)
    agent.represent(batch, streams)
    next_action = torch.rand(1, 32, ACT, requires_grad=True) * 2 - 1
    target_bonus = agent.target_bonus(batch, next_action)
    actor_bonus = agent.actor_bonus(batch, next_action)
    assert target_bonus is actor_bonus  # computed once per update
    assert not target_bonus.requires_grad and target_bonus.shape == (1, 32)
    history, length = batch.extras["action_history"]
    w = int(batch.extras["lz_window"][0])
    for i in range(32):
        n = min(w, int(length[0, i]))
        h = history[0, i, history.shape[2] - n:].numpy()
        assert target_bonus[0, i].item() == RAW - lz4_extra_bytes(h, next_action[0, i].detach())


def test_lzsac_without_histories_says_what_is_missing():
    agent = make_agent("lzsac")
    streams = SeedStreams([0], CPU)
    batch = filled_buffer().sample(32, streams)
    with pytest.raises(KeyError, match="action_history"):
        agent.update(batch, streams)


# ----- lzsac: the replay windows -----

def fill_episodes(buffer, lengths, first_episode=0, k=1):
    """Episodes with distinguishable actions: a = (episode / 100, t / 100). Returns one
    (episode, t) per env step."""
    log = []
    for episode, length in enumerate(lengths, start=first_episode):
        for t in range(length):
            end = t == length - 1
            action = np.tile([episode / 100.0, t / 100.0], (k, 1))
            buffer.add(np.zeros((k, OBS), np.float32), action, np.zeros(k), np.full(k, end),
                       np.zeros(k, bool), np.zeros((k, OBS), np.float32), np.full(k, t))
            log.append((episode, t))
    return log


def check_every_window(buffer, log, window):
    """Every sampleable slot's window against the true record of env steps `log`."""
    live = len(buffer)
    oldest = len(log) - live  # env step held by the oldest live slot
    slots = (buffer.oldest_slot() + torch.arange(live)) % buffer.capacity
    actions, length = buffer.action_history(slots.unsqueeze(0), window)
    assert actions.shape == (1, live, window, ACT)
    for i in range(live):
        g = oldest + i
        episode, t = log[g]
        start = max(g - window + 1, g - t, oldest)  # same episode, and still in the ring
        n = g - start + 1
        assert int(length[0, i]) == n, (g, log[g])
        got = actions[0, i, window - n:].numpy()
        want = np.array([[log[j][0] / 100.0, log[j][1] / 100.0] for j in range(start, g + 1)],
                        np.float32)
        np.testing.assert_array_equal(got, want)
        assert (got[:, 0] == np.float32(episode / 100.0)).all()  # never crosses an episode
        assert not actions[0, i, : window - n].any()  # zero padding, no other episode


@pytest.mark.parametrize("window", [1, 3, 8, 49])
def test_replay_windows_never_cross_an_episode_boundary(window):
    buffer = ReplayBuffer(1, 1000, OBS, ACT, CPU)
    rng = np.random.default_rng(4)
    log = fill_episodes(buffer, rng.integers(1, 15, 40).tolist())
    check_every_window(buffer, log, window)


@pytest.mark.parametrize("window", [3, 20, 49])
def test_replay_windows_handle_ring_wraparound(window):
    buffer = ReplayBuffer(1, 37, OBS, ACT, CPU)
    rng = np.random.default_rng(5)
    lengths = [60] + rng.integers(1, 15, 20).tolist() + [50]  # long ones straddle the wrap
    log = fill_episodes(buffer, lengths)
    assert len(log) > 3 * buffer.capacity
    check_every_window(buffer, log, window)
    # and after each further short episode, as the oldest slot moves around the ring
    for extra in range(40):
        log += fill_episodes(buffer, [1 + extra % 5], first_episode=len(lengths) + extra)
        check_every_window(buffer, log, window)


def test_replay_windows_are_per_seed():
    buffer = ReplayBuffer(2, 100, OBS, ACT, CPU)
    for t in range(10):  # seed 0: one episode; seed 1: episodes of 3 steps
        action = np.array([[0.0, t / 100.0], [1.0, t / 100.0]])
        buffer.add(np.zeros((2, OBS), np.float32), action, np.zeros(2),
                   np.array([False, t % 3 == 2]), np.zeros(2, bool),
                   np.zeros((2, OBS), np.float32), np.array([t, t % 3]))
    actions, length = buffer.action_history(torch.tensor([[9], [9]]), 5)
    assert length.tolist() == [[5], [1]]
    assert actions[1, 0, -1].tolist() == pytest.approx([1.0, 0.09])
    assert actions[0, 0, :, 1].tolist() == pytest.approx([0.05, 0.06, 0.07, 0.08, 0.09])


# ----- every method through the trainer: the train.csv columns it fills -----

@pytest.mark.parametrize("name", NAMES)
def test_train_csv_fills_exactly_the_columns_that_apply(tmp_path, name):
    cfg = make_config(name, "Pendulum-v1", 0, 300,
                      {"learning_starts": 100, "batch_size": 32, "hidden_size": 32,
                       "eval_every": 300, "eval_episodes": 1, "log_every": 100,
                       "checkpoint_every": 300, "threads": 1})
    train(cfg, tmp_path / name, progress=False)
    rows = read_csv(tmp_path / name / "train.csv")
    assert len(rows) == 2 and tuple(rows[0]) == TRAIN_COLUMNS
    cls = registry.get(name)
    for row in rows:
        for column in INFO_COLUMNS:
            assert (row[column] != "") == (column in cls.logs), (name, column, row[column])
        assert all(row[c] != "" for c in ("critic_loss", "actor_loss", "entropy_coef", "sps"))


# ----- learning (slow) -----

# 64 units, not SPEC's 256: the claim is that each method's terms let it learn, and a 4x
# narrower network learns InvertedPendulum about as fast (first return >= 900 on a 2-core
# EPYC, seed 0, at 64 / 256 units: sac 9k/9k, cprl 12k/13k, rpc 12k/12k, vib 12k/10k,
# lzsac 15k/10k, non_infonce 12k/12k, non_cp 12k/10k) for about half the time. SPEC's sizes
# learn in the quickstart and the shipped sweeps (docs/performance.md, Test suite time).
LEARN_HIDDEN = 64


@pytest.mark.slow
# sac and cprl are held to the stricter 15k-step budget in tests/test_train.py.
@pytest.mark.parametrize("name", [n for n in NAMES if n not in ("sac", "cprl")])
def test_learns_inverted_pendulum_within_20k_steps(tmp_path, name):
    cfg = make_config(name, "InvertedPendulum-v5", 0, 20_000,
                      {"learning_starts": 1000, "eval_every": 2000, "eval_episodes": 5,
                       "checkpoint_every": 10**9, "threads": 1, "hidden_size": LEARN_HIDDEN})
    returns = []

    def on_eval(rows):
        returns.append(rows[0]["return_mean"])

    # The claim is "within 20k steps": stop at the first evaluation that reaches 900.
    train(cfg, tmp_path / name, on_eval=on_eval, progress=False,
          should_stop=lambda: bool(returns) and returns[-1] >= 900)
    rows = read_csv(tmp_path / name / "eval.csv")
    logged = [float(r["return_mean"]) for r in rows]
    assert logged == pytest.approx(returns)
    steps = [int(r["step"]) for r in rows]
    print(f"\n{name}: eval returns {dict(zip(steps, logged, strict=True))}")
    assert max(logged) >= 900, (name, dict(zip(steps, logged, strict=True)))
