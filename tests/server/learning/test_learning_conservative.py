"""pandr-c: the value ensemble, the ranking term, conservative ascent in a trust region,
the closed form's sign rule, leave-variants-out training and the fallback field."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from server.learning.adaptation import (
    EnsembleObjective,
    NeuralObjective,
    TrustRegion,
    gradient_ascent,
    paired_gain,
    quadratic_optimum,
    value_objective,
)
from server.learning.checkpoint import model_from_safetensors, model_to_safetensors
from server.learning.inference import adapt, encode_context, switch_gain
from server.learning.metrics import spearman, within_variant_spearman
from server.learning.presets import make_config
from server.learning.trainer import EmbeddingBank, ValueTrainer, train
from server.learning.value import (
    QuadraticValue,
    ValueEnsemble,
    adversarial_embeddings,
    conservative_objective_loss,
    value_ranking_loss,
)
from tests.server.learning.budgets import SHORT


@pytest.fixture(scope="module")
def conservative(tiny_data):
    return train(tiny_data, "pandr-c", make_config("smoke", {**SHORT, "value_heads": 3}), seed=0)


def _ensemble(seed: int = 0) -> ValueEnsemble:
    torch.manual_seed(seed)
    return ValueEnsemble(obs_dim=3, env_dim=2, policy_dim=4, hidden=16, heads=4)


def test_ensemble_forward_is_the_mean_of_its_heads():
    value = _ensemble()
    s, z_e, z_pi = torch.randn(5, 3), torch.randn(5, 2), torch.randn(5, 4)
    heads = value.forward_heads(s, z_e, z_pi)
    assert heads.shape == (4, 5)
    assert torch.allclose(value(s, z_e, z_pi), heads.mean(dim=0))
    assert not torch.allclose(heads[0], heads[1])  # own initialisations
    with pytest.raises(ValueError, match="value_heads"):
        ValueEnsemble(3, 2, 4, heads=1)


def test_lower_confidence_bound_and_its_gradient_equal_autograd():
    value = _ensemble(1)
    states, z_e = torch.randn(6, 3), torch.randn(1, 2)
    objective = value_objective(value, states, z_e, kappa=0.7)
    assert isinstance(objective, EnsembleObjective)
    z = torch.randn(5, 4, requires_grad=True)
    heads = torch.stack(
        [
            h(states.repeat(5, 1), z_e.expand(30, -1), z.repeat_interleave(6, dim=0))
            .view(5, 6)
            .mean(dim=1)
            for h in value.heads
        ]
    )
    bound = heads.mean(dim=0) - 0.7 * heads.std(dim=0, unbiased=False)
    (expected,) = torch.autograd.grad(bound.sum(), z)
    values, gradient = objective.value_and_grad(z.detach())
    assert torch.allclose(values, bound.detach(), atol=1e-5)
    assert torch.allclose(gradient, expected, atol=1e-5)
    mean, std = objective.spread(z.detach())
    assert torch.allclose(mean - 0.7 * std, values, atol=1e-6)
    assert isinstance(objective.heads[0], NeuralObjective)


def test_paired_gain_is_the_heads_mean_and_spread_of_their_differences():
    value = _ensemble(2)
    states, z_e = torch.randn(6, 3), torch.randn(1, 2)
    objective = value_objective(value, states, z_e, kappa=0.7)  # kappa does not enter
    z, baseline = torch.randn(4), torch.randn(4)
    per_head = value.forward_heads(
        states.repeat(2, 1), z_e.expand(12, -1), torch.stack([z] * 6 + [baseline] * 6)
    )  # (E, 12): the first 6 columns at z, the last 6 at baseline
    differences = per_head[:, :6].mean(dim=1) - per_head[:, 6:].mean(dim=1)
    gain, spread = paired_gain(objective, z, baseline)
    differences = differences.detach()
    assert gain == pytest.approx(float(differences.mean()), abs=1e-5)
    assert spread == pytest.approx(float(differences.std(unbiased=False)), abs=1e-5)
    assert paired_gain(objective, z, z) == (0.0, 0.0)
    # a bias every head shares cancels in the pair: the spread is the heads' disagreement
    # about the difference, not about each value
    _, unpaired = objective.spread(torch.stack([z, baseline]))
    assert spread != pytest.approx(float(unpaired[0]))


def test_ascent_never_leaves_the_trust_region():
    value = _ensemble(2)
    objective = value_objective(value, torch.randn(4, 3), torch.randn(1, 2), kappa=0.0)
    embeddings = torch.randn(7, 4) * torch.tensor([0.1, 1.0, 2.0, 0.5])
    starts = embeddings[:5]
    region = TrustRegion.around(starts, embeddings, radius=0.3)
    trace = gradient_ascent(objective, starts, steps=40, lr=5.0, region=region)
    distances = torch.stack([region.distance(z) for z in trace.iterates])
    assert float(distances.max()) <= 0.3 + 1e-5
    assert float(distances[-1].max()) > 0.29  # the big steps did reach the boundary
    free = gradient_ascent(objective, starts, steps=40, lr=5.0)
    assert float(region.distance(free.iterates[-1]).max()) > 0.3
    inside = starts + 0.01
    assert torch.equal(region.project(inside), inside)


def test_ranking_loss_counts_only_same_variant_pairs_of_different_policies():
    predictions = torch.tensor([0.1, 0.5, 0.9, 0.3])
    targets = torch.tensor([0.2, 0.2, 1.0, 0.0])
    variants = torch.tensor([0, 0, 1, 1])
    policies = torch.tensor([0, 1, 0, 1])
    # pairs (0, 1) and (2, 3), both orders: ((0.1-0.5)-(0))^2 = 0.16, ((0.9-0.3)-1)^2 = 0.16
    loss = value_ranking_loss(predictions, targets, variants, policies)
    assert float(loss) == pytest.approx(0.16)
    shifted = value_ranking_loss(
        predictions + torch.tensor([1.0, 1.0, -2.0, -2.0]), targets, variants, policies
    )
    assert float(shifted) == pytest.approx(0.16)  # blind to a per-variant offset
    none = value_ranking_loss(predictions, targets, torch.arange(4), policies)
    assert float(none) == 0.0


def test_spearman_within_variants():
    assert spearman(torch.tensor([1.0, 2, 3]), torch.tensor([10.0, 20, 30])) == pytest.approx(1)
    assert spearman(torch.tensor([1.0, 2, 3]), torch.tensor([3.0, 2, 1])) == pytest.approx(-1)
    predicted = torch.tensor([1.0, 2, 3, 3, 2, 1])
    realised = torch.tensor([1.0, 2, 3, 1, 2, 3])
    variants = torch.tensor([0, 0, 0, 1, 1, 1])
    policies = torch.tensor([0, 1, 2, 0, 1, 2])
    assert within_variant_spearman(predicted, realised, variants, policies) == pytest.approx(0)
    assert within_variant_spearman(
        predicted[:3], realised[:3], variants[:3], policies[:3]
    ) == pytest.approx(1)


def test_sign_rule_puts_the_supported_sign_first():
    torch.manual_seed(0)
    value = QuadraticValue(obs_dim=3, env_dim=2, policy_dim=4, hidden=8)
    states, z_e = torch.randn(3, 3), torch.randn(1, 2)
    (plus, minus), _ = quadratic_optimum(value, states, z_e)
    for supported in (plus, minus):
        near = supported + 0.05 * torch.randn(6, 4)
        candidates, values = quadratic_optimum(value, states, z_e, near)
        assert torch.allclose(candidates[0], supported)
        assert values[0] == pytest.approx(float(values[1]), rel=1e-5)  # V is even in z


@pytest.mark.slow  # trains a model
def test_pandr_c_trains_an_ensemble_that_round_trips(conservative, tiny_data):
    assert isinstance(conservative.value, ValueEnsemble)
    assert len(conservative.value.heads) == 3 and conservative.spec.value_heads == 3
    assert "value_spearman" in conservative.metrics
    blob, config = model_to_safetensors(conservative)
    loaded = model_from_safetensors(blob, config)
    s = torch.as_tensor(tiny_data.initial_states()[:4])
    z_e, z_pi = torch.randn(4, 8), torch.randn(4, 8)
    assert torch.equal(
        loaded.value.forward_heads(s, z_e, z_pi), conservative.value.forward_heads(s, z_e, z_pi)
    )


@pytest.mark.slow  # trains a model
def test_conservative_adapt_reports_spread_ranked_collector_and_fallback(conservative, tiny_data):
    steps = int(tiny_data.lengths[0])
    obs = tiny_data.observations[: steps + 1]
    z_e = encode_context(conservative, obs[:-1], tiny_data.actions[:steps], obs[1:])
    states = tiny_data.initial_states()[:4]
    answer = adapt(conservative, z_e, states, steps=20, lr=0.5, kappa=1.0, radius=0.5)
    assert answer["kappa"] == 1.0 and answer["radius"] == 0.5
    assert answer["predicted_std"] > 0
    assert len(answer["policies"]) == len(conservative.policy_ids)
    best = max(answer["policies"], key=lambda p: p["predicted_value"])
    assert answer["ranked"] == best
    bound = answer["predicted_value"] - answer["predicted_std"]
    assert answer["gain_confident"] is (bound > best["predicted_value"])
    # every candidate within the radius of the collector embedding it started from
    region = TrustRegion.around(conservative.policy_centroids, conservative.policy_centroids, 0.5)
    for candidate in answer["candidates"]:
        start = candidate["start"] % len(conservative.policy_ids)
        offset = (torch.tensor(candidate["z_pi"]) - region.centers[start]) / region.scale
        assert float(offset.norm()) <= 0.5 + 1e-5
    # kappa 0 and radius 0: the starts themselves, the best by mean V
    still = adapt(conservative, z_e, states, steps=5, kappa=0.0, radius=0.0)
    assert np.allclose(
        still["z_pi"],
        conservative.policy_centroids[
            conservative.policy_ids.index(still["ranked"]["policy"])
        ].numpy(),
        atol=1e-6,
    )
    assert still["gain_confident"] is False
    # the incumbent rule: the V-ranked collector against itself gains nothing; against the
    # collector V ranks last, the heads' paired gain, confident where its bound is above 0
    ranked_policy = still["ranked"]["policy"]
    itself = adapt(
        conservative, z_e, states, steps=5, kappa=0.0, radius=0.0, incumbent=ranked_policy
    )
    assert abs(itself["incumbent"]["gain"]) < 1e-4  # float noise of two paths
    assert itself["incumbent"]["confident"] is False
    worst = min(still["policies"], key=lambda row: row["predicted_value"])["policy"]
    rule = adapt(conservative, z_e, states, steps=5, kappa=0.0, radius=0.0, incumbent=worst)[
        "incumbent"
    ]
    assert rule["kappa"] == conservative.config.adapt_incumbent_kappa == 1.0
    assert rule["gain"] > 0 and rule["gain_std"] > 0
    assert rule["confident"] is (rule["gain"] - rule["gain_std"] > 1e-4)
    assert (rule["gain"], rule["gain_std"]) == pytest.approx(
        switch_gain(conservative, z_e, states, still["ranked"]["z_pi"], worst)
    )
    with pytest.raises(ValueError, match="incumbent: policy 987654"):
        adapt(conservative, z_e, states, steps=0, incumbent=987654)


@pytest.mark.slow  # trains a model
def test_excluded_variants_never_reach_training(tiny_data):
    config = make_config("smoke", {**SHORT, "exclude_variants": [1]})
    model = train(tiny_data, "pandr-no-mi", config, seed=0)
    held = [v for v in tiny_data.variant_ids if v != 1]
    assert model.variant_ids == held
    assert model.info["excluded_variants"] == [1]
    kept = tiny_data.without([1])
    assert set(kept.variant.tolist()) == set(held)
    assert kept.num_episodes == int((tiny_data.variant != 1).sum())
    first = int(np.flatnonzero(tiny_data.variant != 1)[0])
    start = tiny_data.offsets[first] + first
    assert np.array_equal(
        kept.observations[: tiny_data.lengths[first] + 1],
        tiny_data.observations[start : start + tiny_data.lengths[first] + 1],
    )


@pytest.mark.slow  # trains a model
def test_excluded_policies_never_reach_training(tiny_data):
    dropped = tiny_data.policy_ids[0]
    config = make_config("smoke", {**SHORT, "exclude_policies": [dropped]})
    model = train(tiny_data, "pandr-no-mi", config, seed=0)
    assert dropped not in model.policy_ids and len(model.policy_ids) == 2
    assert model.info["excluded_policies"] == [dropped]
    assert tiny_data.without() is tiny_data


class _Linear(torch.nn.Module):
    """V = w . z_pi: its ascent direction is known in closed form."""

    def __init__(self, weights: torch.Tensor):
        super().__init__()
        self.weights = torch.nn.Parameter(weights)

    def forward(self, states, z_e, z_pi):
        return z_pi @ self.weights


def test_adversarial_embeddings_take_steepest_steps_in_the_metric():
    head = _Linear(torch.tensor([1.0, -2.0, 0.0]))
    scale = torch.tensor([1.0, 0.5, 2.0])
    z = torch.zeros(4, 3)
    moved = adversarial_embeddings(head, torch.zeros(4, 1), torch.zeros(4, 1), z, scale, 3, 0.2)
    # in whitened coordinates u = z / scale, V = (w * scale) . u: steps along w * scale
    direction = head.weights.detach() * scale
    expected = 3 * 0.2 * scale * direction / direction.norm()
    assert torch.allclose(moved, expected.expand(4, 3), atol=1e-6)
    assert torch.allclose(((moved - z) / scale).norm(dim=-1), torch.full((4,), 0.6))
    assert not moved.requires_grad and head.weights.grad is None


def test_conservative_objective_loss_is_the_gap_it_lowers():
    head = _Linear(torch.tensor([1.0, 1.0]))
    z = torch.zeros(3, 2)
    moved = z + 1.0
    predictions = head(None, None, z)
    loss = conservative_objective_loss(head, None, None, predictions, moved)
    assert loss.item() == pytest.approx(2.0)
    loss.backward()
    # d/dw [mean(moved @ w) - mean(z @ w)] = mean(moved - z): a step lowers V at moved
    assert torch.allclose(head.weights.grad, torch.ones(2))


@pytest.mark.slow  # two trainings
def test_pandr_com_trains_its_heads_lower_where_ascent_leads(tiny_data):
    config = make_config("smoke", {"segment_length": 20, "value_heads": 3, "com_weight": 2.0})
    models = {name: train(tiny_data, name, config, seed=0) for name in ("pandr-c", "pandr-com")}
    assert "conservative" in models["pandr-com"].info["final_losses"]["value"]
    assert "conservative" not in models["pandr-c"].info["final_losses"]["value"]
    steps = int(tiny_data.lengths[0])
    obs = tiny_data.observations[: steps + 1]
    states = tiny_data.initial_states()[:4]
    gaps = {}
    for name, model in models.items():
        z_e = encode_context(model, obs[:-1], tiny_data.actions[:steps], obs[1:])
        answer = adapt(model, z_e, states, steps=50, lr=0.5, kappa=0.0, radius=2.0)
        gaps[name] = answer["predicted_value"] - answer["ranked"]["predicted_value"]
    # ascent off the collectors: COMs' heads promise less of a gain than pandr-c's
    assert 0.0 <= gaps["pandr-com"] < gaps["pandr-c"]


def test_variant_bootstrap_gives_each_head_whole_variants_drawn_with_replacement():
    rows_per_variant, variants = 8, 6
    n = rows_per_variant * variants
    bank = EmbeddingBank(
        states=torch.zeros(n, 3),
        z_e=torch.zeros(n, 2),
        z_pi=torch.zeros(n, 4),
        returns=torch.zeros(n),
        variants=torch.arange(variants).repeat_interleave(rows_per_variant),
        policies=torch.zeros(n, dtype=torch.long),
    )
    config = make_config("smoke", {"value_bootstrap_unit": "variants"})
    trainer = ValueTrainer(_ensemble(3), config, bank, torch.zeros(n))
    samples = trainer._bootstrap_rows(torch.Generator().manual_seed(0))
    assert samples.shape == (4, n)
    seen = [set(bank.variants[head].tolist()) for head in samples]
    # each head sees only some variants (6 draws of 6 leave one out with probability 1 -
    # 6!/6^6 per head), and the heads' samples differ
    assert any(len(s) < variants for s in seen)
    assert len({frozenset(s) for s in seen}) > 1
    assert make_config("smoke").value_bootstrap_unit == "episodes"
    with pytest.raises(ValueError, match="value_bootstrap_unit"):
        make_config("smoke", {"value_bootstrap_unit": "policies"})
