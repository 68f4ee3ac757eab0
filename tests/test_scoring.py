"""The scorer, Bradley-Terry training and the learned potential-difference reward."""

from __future__ import annotations

import copy
from dataclasses import replace

import numpy as np
import pytest
import torch

from mapl.config.methods import mapl_config_from_dict
from mapl.errors import ConfigError
from mapl.rewards.lambdas import LAMBDA_PRESETS, PAPER_LAMBDAS, resolve_lambdas
from mapl.rewards.learned import LearnedReward
from mapl.scoring.model import PreferenceScorer, ScorerConfig
from mapl.scoring.train import PairData, ScorerTrainConfig, bradley_terry_loss, pair_accuracy, train_scorer
from mapl.sim import state_record as sr
from mapl.sim.features import STATE_DIM, LiveStateFeatures, stack_features

SMALL = {"embed_dim": 32, "num_heads": 2, "ff_dim": 64}


def test_bradley_terry_loss_values_and_gradient_direction():
    s0 = torch.zeros(1, 6, 2, requires_grad=True)
    s1 = torch.zeros(1, 6, 2, requires_grad=True)
    target = torch.tensor([[1.0, 0.5]])  # head 0: tau1 better; head 1: a tie
    loss = bradley_terry_loss(s0, s1, target)
    assert loss.item() == pytest.approx(2 * np.log(2), rel=1e-6)  # p = 0.5 on both heads
    loss.backward()
    assert (s1.grad[..., 0] < 0).all() and (s0.grad[..., 0] > 0).all()  # descent raises tau1, lowers tau0
    assert torch.allclose(s1.grad[..., 1], torch.zeros(1, 6))  # a tie at equal returns is already optimal
    # missing labels (NaN) contribute nothing
    nan = torch.tensor([[float("nan"), 1.0]])
    part = bradley_terry_loss(torch.zeros(1, 6, 2), torch.zeros(1, 6, 2), nan)
    assert part.item() == pytest.approx(np.log(2))
    # confident and right is cheap, confident and wrong is expensive
    good = bradley_terry_loss(torch.zeros(1, 6, 1), torch.ones(1, 6, 1), torch.tensor([[1.0]]))
    bad = bradley_terry_loss(torch.ones(1, 6, 1), torch.zeros(1, 6, 1), torch.tensor([[1.0]]))
    assert good.item() < 0.01 < 5.0 < bad.item()


def synthetic_pairs(n, rng, d=STATE_DIM, m=6):
    x = rng.normal(size=(n, 2, m, d)).astype(np.float32)
    f0 = -np.abs(x[..., 0]).sum(-1)  # objective a: small |feature 0|
    f1 = x[..., 3].sum(-1) - 0.5 * x[..., 5].sum(-1)  # objective b: linear in features 3 and 5
    y = np.stack([(f0[:, 1] > f0[:, 0]), (f1[:, 1] > f1[:, 0])], axis=1).astype(np.float32)
    return PairData(x, y)


def test_scorer_learns_a_known_preference_function():
    torch.manual_seed(0)  # the initial weights: independent of the tests that ran before
    rng = np.random.default_rng(0)
    train, test = synthetic_pairs(2000, rng), synthetic_pairs(300, rng)
    model = PreferenceScorer(ScorerConfig(objectives=["a", "b"], **SMALL))
    cfg = ScorerTrainConfig(epochs=15, batch_size=64, lr_schedule=[(2e-3, 10), (5e-4, 15)], val_fraction=0.1)
    result = train_scorer(model, train, cfg)
    acc = pair_accuracy(model, test)
    assert acc["a"] >= 0.9 and acc["b"] >= 0.9, acc
    assert set(result["val_accuracy"]) == {"a", "b"} and result["train_loss"][-1] < result["train_loss"][0]


def test_bf16_training_learns_the_same_preference_function_and_keeps_float32_weights():
    rng = np.random.default_rng(0)
    train, test = synthetic_pairs(2000, rng), synthetic_pairs(300, rng)
    accuracy, losses = {}, {}
    for precision in ("fp32", "bf16"):
        torch.manual_seed(0)
        model = PreferenceScorer(ScorerConfig(objectives=["a", "b"], **SMALL))
        cfg = ScorerTrainConfig(epochs=15, batch_size=64, lr_schedule=[(2e-3, 10), (5e-4, 15)], precision=precision)
        losses[precision] = train_scorer(model, train, cfg)["train_loss"]
        accuracy[precision] = pair_accuracy(model, test)
        assert all(p.dtype == torch.float32 for p in model.parameters())
    assert min(accuracy["bf16"].values()) >= 0.9, accuracy
    assert abs(losses["bf16"][-1] - losses["fp32"][-1]) < 0.1 * losses["fp32"][-1], losses
    assert losses["bf16"] != losses["fp32"]  # the products really ran in bfloat16
    with pytest.raises(ConfigError, match="precision"):
        ScorerTrainConfig(precision="fp16")


def test_a_fine_tune_starts_from_the_trained_scorer_and_keeps_its_feature_scale():
    rng = np.random.default_rng(1)
    first, shifted = synthetic_pairs(1000, rng), synthetic_pairs(1000, rng)
    shifted.states[..., 7] = 3.0 * shifted.states[..., 7] + 2.0  # a column no objective reads, on a new scale
    cfg = ScorerTrainConfig(epochs=8, batch_size=64, lr_schedule=[(2e-3, 8)])
    torch.manual_seed(0)
    model = PreferenceScorer(ScorerConfig(objectives=["a", "b"], **SMALL))
    train_scorer(model, first, cfg)
    mean, std = model.feature_mean.clone(), model.feature_std.clone()
    warm = train_scorer(copy.deepcopy(model), shifted, replace(cfg, epochs=2), warm=True)["train_loss"]
    fresh_model = PreferenceScorer(ScorerConfig(objectives=["a", "b"], **SMALL))
    fresh = train_scorer(fresh_model, shifted, replace(cfg, epochs=2))["train_loss"]
    assert warm[0] < 0.8 * fresh[0], (warm, fresh)  # it goes on from what was learned
    assert not torch.equal(fresh_model.feature_mean, mean)  # from scratch: fitted on the new states
    tuned = copy.deepcopy(model)
    train_scorer(tuned, shifted, replace(cfg, epochs=1), warm=True)
    assert torch.equal(tuned.feature_mean, mean) and torch.equal(tuned.feature_std, std)


def test_a_head_with_its_own_inputs_ignores_every_other_column_in_both_paths():
    torch.manual_seed(0)
    inputs = [[0, 1, 19], [13]]
    model = PreferenceScorer(ScorerConfig(objectives=["a", "b"], head_inputs=inputs, **SMALL)).eval()
    x = torch.randn(6, STATE_DIM)
    moved = x.clone()
    moved[:, 13] += 3.0  # b's only column
    moved[:, 5] -= 2.0  # a column no head reads
    before, after = model.score_states(x), model.score_states(moved)
    assert torch.equal(before[:, 0], after[:, 0]) and not torch.allclose(before[:, 1], after[:, 1])
    assert torch.allclose(model(x.reshape(2, 3, -1)).reshape(6, -1), before)  # the sequence path agrees
    sequences = PreferenceScorer(
        ScorerConfig(objectives=["a", "b"], head_inputs=inputs, context="trajectory", **SMALL)
    ).eval()
    assert torch.equal(sequences(x.reshape(2, 3, -1))[..., 0], sequences(moved.reshape(2, 3, -1))[..., 0])
    for bad in ([[0]], [[0], []], [[0], [STATE_DIM]]):
        with pytest.raises(ConfigError, match="head_inputs"):
            ScorerConfig(objectives=["a", "b"], head_inputs=bad, **SMALL)


def test_prompt_inputs_give_each_head_the_columns_of_the_features_its_teacher_sees():
    from mapl.methods.mapl import head_inputs
    from mapl.objectives.prompts import build_queries
    from mapl.objectives.spec import load_objectives
    from mapl.sim.features import BASE_DIM, FEATURES, feature_columns

    start = {name: sum(f.width for f in list(FEATURES.values())[:i]) for i, name in enumerate(FEATURES)}
    velocity, stability, smoothness = head_inputs(build_queries("momq", load_objectives()))
    assert {start["lin_vel_xy"], start["commands"], BASE_DIM, BASE_DIM + 2} <= set(velocity)
    assert start["base_height"] in stability and start["base_height"] not in velocity
    assert start["roll_pitch"] not in velocity + stability + smoothness  # no prompt shows the tilt
    assert start["action_change"] in smoothness
    (overall,) = head_inputs(build_queries("sosq", load_objectives()))
    assert set(velocity + stability + smoothness) <= set(overall)
    assert feature_columns(["yaw_rate"]) == [start["yaw_rate"]]  # no error without the commands
    with pytest.raises(ValueError, match="unknown features"):
        feature_columns(["tilt"])


def test_paper_schedule_and_defaults():
    cfg = ScorerTrainConfig()
    assert (cfg.batch_size, cfg.epochs) == (32, 80)
    assert [cfg.lr_at(e) for e in (0, 19, 20, 69, 70, 79)] == [4e-5, 4e-5, 3e-5, 3e-5, 8e-5, 8e-5]
    arch = ScorerConfig()
    assert (arch.embed_dim, arch.num_layers, arch.num_heads, arch.ff_dim, arch.dropout) == (256, 2, 4, 512, 0.1)


def encoder_scores(model: PreferenceScorer, seq: torch.Tensor) -> torch.Tensor:
    """The scores as ``nn.TransformerEncoder`` computes them, each state attending only to itself."""
    x = model.embed((seq - model.feature_mean) / model.feature_std)
    alone = ~torch.eye(seq.shape[1], dtype=torch.bool)
    h = model.final_norm(model.trunk(x, mask=alone))
    return torch.cat([head(h) for head in model.heads.values()], dim=-1)


def test_the_per_state_path_computes_what_the_transformer_encoder_computes():
    model = PreferenceScorer(ScorerConfig(**SMALL)).eval()
    seq = torch.randn(5, 6, STATE_DIM)
    per_state = model.score_states(seq.reshape(-1, STATE_DIM)).reshape(5, 6, -1)
    assert torch.allclose(per_state, encoder_scores(model, seq), atol=1e-5)
    assert torch.allclose(model(seq), per_state, atol=1e-6)
    # "state" context: a state's score does not depend on its neighbours
    other = seq.clone()
    other[:, 1:] = torch.randn(5, 5, STATE_DIM)
    assert torch.allclose(model(other)[:, 0], model(seq)[:, 0], atol=1e-5)


@pytest.mark.parametrize("inputs", [None, [[0, 1, 19], [13, 2]]])
def test_the_folded_inference_path_scores_what_the_layers_compute_and_follows_every_weight_change(inputs):
    torch.manual_seed(0)
    model = PreferenceScorer(ScorerConfig(objectives=["a", "b"], head_inputs=inputs, **SMALL)).eval()
    for norm in (m for m in model.modules() if isinstance(m, torch.nn.LayerNorm)):  # not the identity they start as
        norm.weight.data.uniform_(0.5, 1.5)
        norm.bias.data.normal_(0.0, 0.3)
    model.set_feature_normalisation(torch.randn(STATE_DIM), torch.rand(STATE_DIM) + 0.5)
    states = torch.randn(1500, STATE_DIM)  # several blocks of rows
    with torch.inference_mode():
        folded = model.score_states(states)
    layers = model.score_states(states)  # with autograd on: the unfolded layers
    assert torch.allclose(folded, layers, rtol=1e-5, atol=1e-5) and not torch.equal(folded, layers)
    with torch.no_grad():
        model.trunk.layers[1].linear2.weight.mul_(2.0)  # in place: the folded form must notice
        again = model.score_states(states)
    assert not torch.allclose(again, folded, atol=1e-3)
    assert torch.allclose(again, model.score_states(states), rtol=1e-5, atol=1e-5)
    train_scorer(model, synthetic_pairs(64, np.random.default_rng(0), m=2), ScorerTrainConfig(epochs=1))
    with torch.no_grad():  # trained through flat views, normalisation refitted
        trained = model.score_states(states)
    assert torch.allclose(trained, model.score_states(states), rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("bf16", [False, True])
def test_the_folded_scores_do_not_depend_on_the_block_size_nor_on_casting_the_weights_once(monkeypatch, bf16):
    from mapl.scoring.model import _FoldedScorer

    torch.manual_seed(0)
    model = PreferenceScorer(ScorerConfig(objectives=["a", "b"], head_inputs=[[0, 1, 19], [13, 2]], **SMALL)).eval()
    states = torch.randn(700, STATE_DIM)
    cast = _FoldedScorer._weights

    def scores(rows_per_thread: int, cast_once: bool = True) -> torch.Tensor:
        monkeypatch.setattr(_FoldedScorer, "ROWS_PER_THREAD", rows_per_thread)
        if not cast_once:  # the float32 weights, for autocast to cast at every product as it used to
            monkeypatch.setattr(_FoldedScorer, "_weights", lambda self, dtype: cast(self, None))
        with torch.inference_mode(), torch.autocast("cpu", torch.bfloat16, enabled=bf16):
            return model.score_states(states).float()

    whole = scores(100_000)  # one block
    assert torch.equal(scores(7), whole)  # blocks of a few rows, the last one short
    assert torch.equal(scores(7, cast_once=False), whole)


def test_training_dropout_has_the_transformer_encoders_distribution():
    torch.manual_seed(0)
    model = PreferenceScorer(ScorerConfig(**{**SMALL, "dropout": 0.3})).train()
    one = torch.randn(1, 1, STATE_DIM).expand(20_000, 1, STATE_DIM)  # one state, many dropout draws
    with torch.no_grad():
        ours, theirs = model(one).squeeze(1), encoder_scores(model, one).squeeze(1)
    spread = theirs.std(dim=0)
    assert torch.all((ours.mean(0) - theirs.mean(0)).abs() < 4 * spread / 20_000**0.5 * 2**0.5)
    assert torch.allclose(ours.std(0), spread, rtol=0.05)
    assert not torch.allclose(ours[0], ours[1])  # the draws differ


def test_head_normalisation_and_lambda_weighting():
    model = PreferenceScorer(ScorerConfig(**SMALL)).eval()
    states = torch.randn(2000, STATE_DIM) * 3
    model.normalise_heads(states)
    with torch.no_grad():
        z = model.normalised(model.score_states(states))
    assert torch.allclose(z.mean(0), torch.zeros(3), atol=1e-4)
    assert torch.allclose(z.std(0), torch.ones(3), atol=1e-3)
    lam = resolve_lambdas(model.objectives, LAMBDA_PRESETS["stairs"])
    assert lam.tolist() == pytest.approx([1.5, 1.0, 0.025])
    assert resolve_lambdas(model.objectives, PAPER_LAMBDAS["stairs"]).tolist() == [1.5, 1.0, 0.25]
    reward = LearnedReward(model, lam, num_envs=4, interval=10)
    sigma = reward.potential(states[:4].numpy())
    np.testing.assert_allclose(sigma, (z[:4].numpy() * lam).sum(1), rtol=1e-5, atol=1e-5)
    with pytest.raises(Exception, match="lambda"):
        resolve_lambdas(["velocity", "gait"], LAMBDA_PRESETS["plane"])


def fake_record(n, episode_step, rng):
    rec = sr.empty_record(n)
    for name, (shape, dtype, _) in sr.FIELDS.items():
        rec[name][:] = (
            rng.normal(size=(n, *shape)) if np.issubdtype(dtype, np.floating) else rng.integers(0, 2, (n, *shape))
        )
    rec["episode_step"][:] = episode_step
    return rec


class FakeEnv:
    def __init__(self, record):
        self.state_record = record


def test_potential_difference_telescopes_and_is_zero_across_resets():
    rng = np.random.default_rng(1)
    model = PreferenceScorer(ScorerConfig(**SMALL)).eval()
    reward = LearnedReward(model, np.array([1.5, 1.0, 0.1], np.float32), num_envs=2, interval=3)
    sigmas, rewards = [], []
    # env 0: one 8-step episode; env 1: a 4-step episode, then a new one of 4 steps
    steps = [(t, t) for t in range(1, 5)] + [(t, t - 4) for t in range(5, 9)]
    for s0, s1 in steps:
        env = FakeEnv(fake_record(2, np.array([s0, s1]), rng))
        r = reward(env)
        rewards.append(r)
        sigmas.append(reward.last_sigma.copy())
    rewards, sigmas = np.array(rewards), np.array(sigmas)
    assert rewards[0, 0] == 0.0 and rewards[0, 1] == 0.0  # first step of an episode
    assert rewards[4, 1] == 0.0  # first step after env 1's reset: no difference across the boundary
    np.testing.assert_allclose(rewards[1:, 0].sum(), sigmas[-1, 0] - sigmas[0, 0], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(rewards[5:, 1].sum(), sigmas[-1, 1] - sigmas[4, 1], rtol=1e-5, atol=1e-6)
    score_mode = LearnedReward(model, np.array([1.5, 1.0, 0.1], np.float32), 2, 3, mode="score")
    r = score_mode(FakeEnv(fake_record(2, np.array([1, 1]), rng)))
    np.testing.assert_allclose(r, score_mode.last_sigma)  # the ablation: sigma(s_t) itself


def test_bf16_rewards_follow_the_float32_ones_within_the_rounding_and_stay_float():
    rng = np.random.default_rng(3)
    model = PreferenceScorer(ScorerConfig(**SMALL)).eval()
    model.normalise_heads(torch.randn(512, STATE_DIM))
    lambdas = np.array([1.5, 1.0, 0.1], np.float32)
    rewards = {p: LearnedReward(model, lambdas, num_envs=64, interval=3, precision=p) for p in ("fp32", "bf16")}
    got = {p: [] for p in rewards}
    for t in range(1, 9):
        record = fake_record(64, np.full(64, t), rng)
        for p, reward in rewards.items():
            got[p].append(reward(FakeEnv({k: v.copy() for k, v in record.items()})))
    full, half = np.array(got["fp32"][1:]), np.array(got["bf16"][1:])
    assert half.dtype == full.dtype and rewards["bf16"].last_heads.dtype == np.float32
    error = half - full
    assert 0.0 < np.abs(error).max() and error.std() < 0.1 * full.std(), (error.std(), full.std())
    assert abs(error.mean()) < 0.02 * full.std()
    with pytest.raises(ConfigError, match="precision"):
        LearnedReward(model, lambdas, num_envs=2, interval=3, precision="fp16")
    with pytest.raises(ConfigError, match="reward_precision"):
        mapl_config_from_dict({"reward_precision": "half"})


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs CUDA")
def test_the_learned_reward_on_a_gpu_gives_the_cpu_rewards_and_leaves_the_loop_scorer_on_the_cpu():
    rng = np.random.default_rng(2)
    model = PreferenceScorer(ScorerConfig(**SMALL)).eval()
    lambdas = np.array([1.5, 1.0, 0.1], np.float32)
    on_cpu = LearnedReward(model, lambdas, num_envs=3, interval=3, terminal_potential="zero")
    on_gpu = LearnedReward(model, lambdas, num_envs=3, interval=3, terminal_potential="zero", device="cuda")
    for t in (1, 2, 3):
        record = fake_record(3, np.array([t, t, t]), rng)
        expected = on_cpu(FakeEnv({k: v.copy() for k, v in record.items()}))
        np.testing.assert_allclose(on_gpu(FakeEnv(record)), expected, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(on_gpu.critic_inputs(np.array([False, True, False])),
                               on_cpu.critic_inputs(np.array([False, True, False])), rtol=1e-4, atol=1e-5)  # fmt: skip
    assert next(model.parameters()).device.type == "cpu"
    assert next(on_gpu.scorer.parameters()).device.type == "cuda"


def fall_and_time_out_records(rng) -> list[dict]:
    """Three steps of two envs: env 0 falls on step 3, env 1 times out there."""
    records = [fake_record(2, np.array([t, t]), rng) for t in (1, 2, 3)]
    for r in records:
        r["done"][:], r["time_out"][:] = 0, 0
    records[-1]["done"][:] = 1
    records[-1]["time_out"][:] = [0, 1]
    return records


def test_a_fall_can_end_in_potential_zero_and_a_time_out_keeps_its_own():
    rng = np.random.default_rng(2)
    model = PreferenceScorer(ScorerConfig(**SMALL)).eval()
    lambdas = np.array([1.5, 1.0, 0.1], np.float32)
    records = fall_and_time_out_records(rng)
    got, sigmas = {}, {}
    for terminal in ("state", "zero"):
        reward = LearnedReward(model, lambdas, num_envs=2, interval=3, terminal_potential=terminal)
        got[terminal] = np.array([reward(FakeEnv({k: v.copy() for k, v in r.items()})) for r in records])
        sigmas[terminal] = reward.last_sigma.copy()
    state, zero = got["state"], got["zero"]
    np.testing.assert_allclose(state[:2], zero[:2])
    # the fall: 0 - phi(s_2) instead of phi(s_3) - phi(s_2); the time-out keeps phi(s_3) - phi(s_2)
    np.testing.assert_allclose(zero[2, 0], state[2, 0] - sigmas["state"][0], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(zero[2, 1], state[2, 1], rtol=1e-6)
    with pytest.raises(ConfigError):
        LearnedReward(model, lambdas, num_envs=2, interval=3, terminal_potential="min")


def test_a_reward_floor_makes_all_but_the_lowest_states_earn_more_than_a_fall():
    model = PreferenceScorer(ScorerConfig(**SMALL)).eval()
    reference = torch.randn(4000, STATE_DIM) * 2
    model.normalise_heads(reference)
    reward = LearnedReward(model, np.array([1.5, 1.0, 0.1], np.float32), num_envs=8, interval=3, mode="score")
    plain = reward.potential(reference.numpy())
    assert (plain < 0).mean() > 0.3  # z-scored heads: many states earn less than the 0 of a fall
    reward.set_floor(reference.numpy(), 0.05)
    floored = reward.potential(reference.numpy())
    assert floored.min() == 0.0 and abs((floored == 0).mean() - 0.05) < 0.01
    np.testing.assert_allclose(floored[plain > reward.floor], (plain - reward.floor)[plain > reward.floor])
    reward.set_floor(reference.numpy(), None)
    np.testing.assert_allclose(reward.potential(reference.numpy()), plain)
    for bad in (1.0, -0.1, "low", True):
        with pytest.raises(ConfigError, match="reward_floor"):
            mapl_config_from_dict({"reward_floor": bad})


def test_a_fall_quantile_makes_a_fall_end_in_a_low_potential_instead_of_zero():
    rng = np.random.default_rng(4)
    model = PreferenceScorer(ScorerConfig(**SMALL)).eval()
    reference = torch.randn(4000, STATE_DIM) * 2
    model.normalise_heads(reference)
    lambdas = np.array([1.5, 1.0, 0.1], np.float32)
    records = fall_and_time_out_records(rng)
    got = {}
    for quantile in (None, 0.05):
        reward = LearnedReward(model, lambdas, num_envs=2, interval=3, terminal_potential="zero")
        reward.set_fall_potential(reference.numpy(), quantile)
        got[quantile] = np.array([reward(FakeEnv({k: v.copy() for k, v in r.items()})) for r in records])
    sigmas = reward.potential(reference.numpy())
    assert abs((sigmas < reward.fall_potential).mean() - 0.05) < 0.01 and reward.fall_potential < -1.0
    np.testing.assert_allclose(got[0.05][:2], got[None][:2])  # nothing changes but the fall
    np.testing.assert_allclose(got[0.05][2, 0], got[None][2, 0] + reward.fall_potential, rtol=1e-5)
    np.testing.assert_allclose(got[0.05][2, 1], got[None][2, 1])  # a time-out is not a fall
    for bad in (1.0, -0.1, "low", True):
        with pytest.raises(ConfigError, match="fall_quantile"):
            mapl_config_from_dict({"fall_quantile": bad})
    with pytest.raises(ConfigError, match="fall_quantile needs"):
        mapl_config_from_dict({"fall_quantile": 0.05, "reward_mode": "score"})
    assert mapl_config_from_dict({"fall_quantile": 0.1}).fall_quantile == 0.1
    assert mapl_config_from_dict({"fall_quantile": None}).fall_quantile is None
    assert mapl_config_from_dict({"terminal_potential": "state"}).fall_quantile is None  # auto: no fall potential


def test_raw_heads_and_an_offset_change_the_score_reward_by_their_constants():
    rng = np.random.default_rng(3)
    model = PreferenceScorer(ScorerConfig(**SMALL)).eval()
    model.normalise_heads(torch.randn(2000, STATE_DIM) * 2)
    lambdas = np.array([1.5, 1.0, 0.1], np.float32)
    record = fake_record(2, np.array([2, 5]), rng)
    z = LearnedReward(model, lambdas, 2, 3, mode="score")(FakeEnv({k: v.copy() for k, v in record.items()}))
    raw_reward = LearnedReward(model, lambdas, 2, 3, mode="score", normalise=False)
    raw = raw_reward(FakeEnv({k: v.copy() for k, v in record.items()}))
    with torch.no_grad():
        heads = model.score_states(torch.from_numpy(raw_reward.last_states))
    np.testing.assert_allclose(raw, (heads.numpy() * lambdas).sum(1), rtol=1e-5, atol=1e-6)
    assert not np.allclose(raw, z)  # the z-scoring's per-head shift and scale are gone
    shifted = LearnedReward(model, lambdas, 2, 3, mode="score", offset=-1.0, scale=0.5)
    np.testing.assert_allclose(shifted(FakeEnv(record)), (z - 1.0) * 0.5, rtol=1e-5, atol=1e-6)
    with pytest.raises(ConfigError, match="swap_blend"):
        mapl_config_from_dict({"swap_blend": -1})
    for lag in (-1, 1.5, "2", True):
        with pytest.raises(ConfigError, match="round_lag"):
            mapl_config_from_dict({"round_lag": lag})
    with pytest.raises(ConfigError, match="early_updates"):
        mapl_config_from_dict({"early_updates": [10, 0]})
    with pytest.raises(ConfigError, match="early_updates"):
        mapl_config_from_dict({"early_updates": 10})
    assert mapl_config_from_dict({"early_updates": [25, 10, 10]}).early_updates == [10, 25]


def test_a_blended_swap_moves_sigma_from_the_old_scorer_to_the_new_one_step_by_step():
    rng = np.random.default_rng(4)
    old, new = (PreferenceScorer(ScorerConfig(**SMALL)).eval() for _ in range(2))
    lambdas = np.array([1.5, 1.0, 0.1], np.float32)
    records = [fake_record(2, np.array([t, t]), rng) for t in range(1, 7)]
    for r in records:
        r["done"][:], r["time_out"][:] = 0, 0

    def sigmas(scorer):
        reward = LearnedReward(scorer, lambdas, 2, 3, mode="score")
        return np.array([reward(FakeEnv({k: v.copy() for k, v in r.items()})) for r in records])

    before, after = sigmas(old), sigmas(new)
    blended = LearnedReward(old, lambdas, 2, 3, mode="score")
    got = [blended(FakeEnv({k: v.copy() for k, v in records[0].items()}))]
    blended.swap_scorer(new, blend_steps=4)
    got += [blended(FakeEnv({k: v.copy() for k, v in r.items()})) for r in records[1:]]
    for t, weight in enumerate([0.0, 0.25, 0.5, 0.75, 1.0, 1.0]):
        np.testing.assert_allclose(got[t], weight * after[t] + (1 - weight) * before[t], rtol=1e-5, atol=1e-5)
    assert blended.previous is None  # the old scorer is let go once the blend ends

    potential = LearnedReward(old, lambdas, 2, 3)
    first = potential(FakeEnv({k: v.copy() for k, v in records[0].items()}))
    potential.swap_scorer(new, blend_steps=4)
    second = potential(FakeEnv({k: v.copy() for k, v in records[1].items()}))
    assert (first == 0).all() and (second != 0).all()  # a blended swap does not restart the potential
    potential.swap_scorer(old)
    assert (potential(FakeEnv({k: v.copy() for k, v in records[2].items()})) == 0).all()  # a jump does


def test_live_features_sum_a_trailing_window_within_the_episode():
    rng = np.random.default_rng(2)
    live = LiveStateFeatures(1, interval=3)
    idx = 0
    from mapl.sim.features import FEATURES

    for name in FEATURES:
        if name == "action_change":
            break
        idx += FEATURES[name].width
    values = []
    for t in range(1, 7):
        rec = fake_record(1, np.array([t if t <= 4 else t - 4]), rng)
        values.append(float(rec["action_change"][0]))
        out = live(rec)[0, idx]
        if t <= 4:
            expected = sum(values[max(0, t - 3) : t])
        else:  # a new episode began at t = 5
            expected = sum(values[4:t])
        assert out == pytest.approx(expected, rel=1e-5)


def test_stack_features_matches_state_dim():
    from mapl.sim.features import FEATURES

    feats = {name: np.zeros((3, 6, f.width)) for name, f in FEATURES.items()}
    assert stack_features(feats).shape == (3, 6, STATE_DIM)


def test_offline_and_online_features_give_the_same_state_vectors_on_one_rollout():
    """Downsampled trajectories (what the scorer trains on) and the live record (what it scores in PPO)."""
    import torch

    from mapl.sim.config import make_env_config
    from mapl.sim.features import interval_edges
    from mapl.sim.locomotion import LocomotionEnv
    from mapl.trajectories.buffer import TrajectoryBuffer
    from mapl.trajectories.recorder import TrajectoryRecorder

    env = LocomotionEnv(make_env_config("plane", 4, physics={"num_threads": 1}), seed=4)
    buffer = TrajectoryBuffer(100)
    recorder = TrajectoryRecorder(4, buffer, horizon=60, states=6)
    live = LiveStateFeatures(4, interval=10)
    gen = torch.Generator().manual_seed(4)
    online, steps = [], []
    for _ in range(130):
        env.step(0.5 * torch.randn(4, 12, generator=gen))
        online.append(live(env.state_record).copy())
        steps.append(env.state_record["episode_step"].copy())
        recorder.add(env.state_record)
    online, steps = np.array(online), np.array(steps)
    got = buffer.all()
    offline = stack_features(got.features)  # (n, 6, STATE_DIM)
    ends = interval_edges(60, 6)[1:] - 1
    compared = 0
    for k in range(len(got)):
        e, start = int(got.meta["env"][k]), int(got.meta["start_step"][k])
        for j, end in enumerate(ends):
            t = int(np.flatnonzero(steps[:, e] == start + end)[0])  # the step of state j
            np.testing.assert_allclose(offline[k, j], online[t, e], rtol=1e-5, atol=1e-6)
            compared += 1
    assert compared >= 4 * 2 * 6
    env.close()


def test_critic_boundaries_telescope_with_the_potentials_the_critic_sees():
    from mapl.rewards.potential import PotentialDifference

    diff = PotentialDifference(2, boundary="critic", gamma=0.9)
    steps = np.array([1, 1])
    first = diff(np.array([2.0, 3.0]), steps)
    np.testing.assert_allclose(first, [2.0, 3.0])  # a reset state has potential 0 (its critic column is 0)
    diff.restart()
    swapped = diff(np.array([5.0, 1.0]), steps + 1)
    np.testing.assert_allclose(swapped, [3.0, -2.0])  # across a swap: the difference to what the critic saw
    cut = diff(np.array([6.0, 0.0]), steps + 2, absorbing=np.array([False, True]), time_out=np.array([True, False]))
    np.testing.assert_allclose(cut, [0.1 * 1.0, -1.0])  # time-out: (1 - gamma) x the difference; a fall: -phi
    paper = PotentialDifference(1)
    assert paper(np.array([2.0]), np.array([1]))[0] == 0.0
    with pytest.raises(ValueError):
        PotentialDifference(1, boundary="other")
