"""shared/choices.py, which the client offers as choices, equals the tables the server checks."""

from __future__ import annotations

from typing import get_args

from server.learning.algorithms import ALGORITHMS
from server.learning.presets import ADAPT_ACTS, MIXTURE_EMBEDDINGS, PRESETS
from shared import choices
from shared.domains import DOMAINS
from shared.training_schemas import AdaptIn, JobState, OutcomeIn


def test_algorithm_names_are_the_servers_table() -> None:
    assert choices.ALGORITHMS == tuple(ALGORITHMS)
    trains_world_model = tuple(name for name, spec in ALGORITHMS.items() if spec.world_model)
    assert choices.WORLD_MODEL_ALGORITHMS == trains_world_model


def test_domain_names_are_the_catalogues() -> None:
    assert choices.DOMAINS == tuple(DOMAINS)


def test_train_presets_are_the_servers_presets() -> None:
    assert choices.TRAIN_PRESETS == tuple(PRESETS)


def test_adaptation_choices_are_the_request_schemas() -> None:
    assert choices.ADAPT_INITS == get_args(AdaptIn.model_fields["init"].annotation)
    assert choices.SELECTIONS == get_args(OutcomeIn.model_fields["selection"].annotation)
    assert choices.ACTS == ADAPT_ACTS
    act = AdaptIn.model_fields["act"].annotation
    assert choices.SERVER_ACTS == get_args(next(a for a in get_args(act) if get_args(a)))
    assert choices.MIXTURE_EMBEDDINGS == MIXTURE_EMBEDDINGS
    embedding = AdaptIn.model_fields["mixture_embedding"].annotation
    assert choices.MIXTURE_EMBEDDINGS == get_args(
        next(a for a in get_args(embedding) if get_args(a))
    )


def test_the_client_job_states_are_the_schemas() -> None:
    from client.commands.resources import JOB_STATES

    assert JOB_STATES == get_args(JobState)
