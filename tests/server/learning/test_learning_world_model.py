"""pandr-cm's world model (server/learning/world_model.py) on synthetic data: its context
tells variants apart, its rollouts count rewards while an episode lasts, its training is
reproducible, and a checkpoint carries it."""

from __future__ import annotations

import numpy as np
import torch

from server.learning.checkpoint import model_from_safetensors, model_to_safetensors
from server.learning.data import OfflineData, TransitionTable
from server.learning.presets import make_config
from server.learning.trainer import train
from server.learning.world_model import (
    WorldModel,
    WorldModelConfig,
    WorldModelEnsemble,
    fit_member,
    fit_world_model,
    predicted_returns,
)
from shared.domains.rules import spaceship_rules

SMALL = WorldModelConfig(z_dim=4, hidden=32, members=1, steps=400, batch=16, context_length=20)


def episode_rows(data: OfflineData, table: TransitionTable, episode: int) -> np.ndarray:
    first, last = data.offsets[episode], data.offsets[episode + 1]
    return table.rows[first:last].numpy()


def one_step_error(
    model: WorldModelEnsemble, context: np.ndarray, rows: np.ndarray, obs: int
) -> float:
    z = model.encode(context)
    states = torch.as_tensor(rows[None, :, :obs])
    actions = torch.as_tensor(rows[None, :, obs:-obs])
    predicted = model.step(z, states, actions).next_states
    return float(((predicted[0].numpy() - rows[:, :obs] - rows[:, -obs:]) ** 2).mean())


def test_the_context_tells_the_variants_apart(tiny_data: OfflineData) -> None:
    """On each variant's episodes, the model predicts the next state better from a probe
    of that variant than from a probe of another, and than predicting no change."""
    model = fit_world_model(tiny_data, SMALL, seed=0)
    table, obs = TransitionTable(tiny_data), tiny_data.obs_dim
    variants = tiny_data.variant_index
    own, other, still = [], [], []
    for v in range(tiny_data.num_variants):
        probe, target = np.flatnonzero(variants == v)[:2]
        foreign = np.flatnonzero(variants != v)[0]
        rows = episode_rows(tiny_data, table, target)
        own.append(one_step_error(model, episode_rows(tiny_data, table, probe), rows, obs))
        other.append(one_step_error(model, episode_rows(tiny_data, table, foreign), rows, obs))
        still.append(float((rows[:, -obs:] ** 2).mean()))
    assert np.mean(own) < 0.5 * np.mean(other), (own, other)
    assert np.mean(own) < 0.5 * np.mean(still), (own, still)


def constant_model(end_logit: float, on: float, last: float) -> WorldModel:
    """A model of 2-d states that predicts no state change, a fixed end chance, `on` for
    a step the episode goes on after and `last` for the step it ends with."""
    model = WorldModel(2, 1, z_dim=2, hidden=8)
    dynamics, ends = model.dynamics[-1], model.ends[-1]
    assert isinstance(dynamics, torch.nn.Linear) and isinstance(ends, torch.nn.Linear)
    with torch.no_grad():
        for layer in (dynamics, ends):
            layer.weight.zero_()
        dynamics.bias.zero_()
        ends.bias.copy_(torch.tensor([end_logit, on, last]))
    return model


def test_returns_count_rewards_while_the_episode_lasts() -> None:
    starts = np.zeros((3, 2))
    context = np.zeros((5, 5))

    def still(states: np.ndarray) -> np.ndarray:
        return np.zeros((states.shape[0], 1))

    def returns(model: WorldModel, actors: int, horizon: int) -> np.ndarray:
        ensemble = WorldModelEnsemble([model])
        return predicted_returns(
            ensemble, ensemble.encode(context), [still] * actors, starts, horizon
        )

    # ends at once: only the last step's reward
    np.testing.assert_allclose(returns(constant_model(30.0, 1.0, 0.5), 1, 10), [0.5], rtol=1e-5)
    # never ends early: 9 going-on rewards, then the time limit's last-step reward
    never = constant_model(-30.0, 1.0, 0.5)
    np.testing.assert_allclose(returns(never, 2, 10), [9.5, 9.5], rtol=1e-5)
    # ends with probability 1/2 at each step: alive 1, 1/2, 1/4, then 1/8 at the limit
    halves = returns(constant_model(0.0, 1.0, 3.0), 1, 4)
    expected = sum(0.5**t * (0.5 * 3.0 + 0.5 * 1.0) for t in range(3)) + 0.5**3 * 3.0
    np.testing.assert_allclose(halves, [expected], rtol=1e-5)


def test_a_domains_rules_end_the_rollouts_and_pay_for_them() -> None:
    """A model that predicts no state change, with spaceship-charge's rules: a ship inside
    the room waits out the time limit and is paid by its distance to the door; one
    through the door ends at the first step; the learned heads are not asked."""
    ensemble = WorldModelEnsemble([constant_model(30.0, 1.0, 0.5)])  # would end at once
    inside, beyond = np.array([[2.5, 4.0]]), np.array([[2.5, 5.5]])

    def still(states: np.ndarray) -> np.ndarray:
        return np.zeros((states.shape[0], 1))

    z = ensemble.encode(np.zeros((5, 5)))
    for starts in (inside, beyond):
        returns = predicted_returns(ensemble, z, [still], starts, 50, spaceship_rules)
        np.testing.assert_allclose(returns, [np.exp(-3.0 * abs(starts[0, 1] - 5.0))], rtol=1e-6)


def test_the_same_seed_trains_the_same_model(tiny_data: OfflineData) -> None:
    config = WorldModelConfig(z_dim=4, hidden=16, members=1, steps=20, batch=8, context_length=20)
    first, second = fit_member(tiny_data, config, 3), fit_member(tiny_data, config, 3)
    for a, b in zip(first.state_dict().values(), second.state_dict().values(), strict=True):
        assert torch.equal(a, b)


def test_a_pandr_cm_checkpoint_carries_its_world_model(tiny_arrays) -> None:
    data = OfflineData.from_arrays(tiny_arrays)
    config = make_config("smoke", {"segment_length": 10, "value_heads": 2})
    model = train(data, "pandr-cm", config, seed=0)
    assert model.world_model is not None
    assert len(model.world_model.members) == config.world_model_members
    assert model.info["final_losses"]["world_model"]["world_model"] > 0
    loaded = model_from_safetensors(*model_to_safetensors(model))
    assert loaded.world_model is not None and loaded.spec == model.spec
    for name, tensor in model.world_model.state_dict().items():
        assert torch.equal(tensor, loaded.world_model.state_dict()[name]), name
    plain = train(data, "pandr-c", config, seed=0)
    assert plain.world_model is None and plain.spec.world_model_members == 0
