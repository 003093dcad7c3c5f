"""The Python SDK: the objects `client run` itself uses, from one module (docs/sdk.md).

    from client.sdk import PandrClient, RunOptions, make_env, rollout, run

Connect with `PandrClient`, list models, probe a variant with a training collector
(`rollout.probe`), infer its z_e and adapt z_pi on the server, then act locally with the
decoded policy (`fetch_decoder(...).policy(z_pi)`), or let `choose_policy` apply
`client run`'s fallback rule, or run the whole journey with `run`. Everything here is
numpy, httpx and Gymnasium: no torch (the base install), and the CLI does not import
this module (tests/client/test_cli_imports.py).
"""

from __future__ import annotations

from client import rollout
from client.adaptation import (
    PROBE_STEPS,
    Choice,
    RunOptions,
    RunReport,
    acting_rule,
    choose_policy,
    collector_actor,
    collector_baselines,
    fetch_decoder,
    fetch_value,
    newest_model,
    probe_collector,
    run,
    select_online,
    switching_policy,
    training_collectors,
    verify_choice,
)
from client.api import ApiError, PandrClient, ServerUnreachable
from client.plots import plot_job_history
from client.switching import SwitchingPolicy
from shared.decoder import DecodedPolicy, Decoder
from shared.domains import DOMAINS, get_domain, make_env, variant_params
from shared.policy import Actor, actor_from_safetensors
from shared.value import ValueFunction

__all__ = [
    "DOMAINS",
    "PROBE_STEPS",
    "Actor",
    "ApiError",
    "Choice",
    "DecodedPolicy",
    "Decoder",
    "PandrClient",
    "RunOptions",
    "RunReport",
    "ServerUnreachable",
    "SwitchingPolicy",
    "ValueFunction",
    "acting_rule",
    "actor_from_safetensors",
    "choose_policy",
    "collector_actor",
    "collector_baselines",
    "fetch_decoder",
    "fetch_value",
    "get_domain",
    "make_env",
    "newest_model",
    "plot_job_history",
    "probe_collector",
    "rollout",
    "run",
    "select_online",
    "switching_policy",
    "training_collectors",
    "variant_params",
    "verify_choice",
]
