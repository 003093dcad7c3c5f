"""Leave-variants-out validation of the adaptation settings (pandr-c's acting rule and
switching pool, kappa, trust radius, GA steps and lr), on train variants only.

Some train variants are held out of a validation model's training data, with the
collectors trained on them (`exclude_variants`, `exclude_policies`): as in a test variant,
no collector of the data was trained there. In each of them the client probes (with a
remaining collector), adapts with every setting of the grid, acts as `client run --select
predicted` would (the decoded z_pi, or the V-ranked collector's own policy where the gain
is not confident, or switching among the top collectors) and scores the setting by the
rollouts' return. The best setting becomes the final model's adapt_* config, with the
variants it was chosen on (`tuned_on`). Test variants are never probed, rolled out or
read here: `validation_folds` draws only from the domain's train variants.

The held-out variants come in contiguous blocks of the ordered train grid, one validation
model per block, the blocks at the grid's two ends first. In every catalogue domain a test
variant has no train variant on at least one side of it (the angle grids' test arc, 270 to
360 degrees; halfcheetah's dampings 0.3 and 1.6 beyond the train range): a variant held out
alone between two trained neighbours asks a model to interpolate, an easier question than a
test variant's. A block at the grid's end has no trained neighbour on one side.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from client import rollout
from client.adaptation import (
    RunOptions,
    choose_policy,
    collector_actor,
    fetch_decoder,
    fetch_value,
    probe_of,
    server_act,
    training_collectors,
)
from client.api import PandrClient
from client.mixture import mixture_key
from client.switching import Member, SwitchingPolicy, pool
from shared.choices import TUNING_GRIDS, WORLD_MODEL_ALGORITHMS
from shared.domains import get_domain, make_env

VALIDATION_SHARE = 0.2  # of the train variants, held out by each validation model
FOLDS = 3  # validation models: blocks at the train grid's end, its start, its middle
PROBES = 3  # probes per held-out variant: each its own probe collector, z_e and seeds


@dataclass(frozen=True)
class AdaptSettings:
    kappa: float
    radius: float
    steps: int
    lr: float
    act: str = "decoded"
    pool: int = 3
    embedding: str = "interpolated"  # act "mixture": where V sees a mixture (presets)

    def overrides(self) -> dict[str, float | int | str]:
        return {
            "adapt_kappa": self.kappa,
            "adapt_radius": self.radius,
            "adapt_steps": self.steps,
            "adapt_lr": self.lr,
            "adapt_act": self.act,
            "adapt_pool": self.pool,
            "adapt_mixture_embedding": self.embedding,
        }


# Ordered from the most to the least conservative: the one-standard-error rule (choose)
# prefers the earlier. The first is no adaptation at all: the probe collector acts on.
# Then picking without ascent (0 steps: the answer is a collector's embedding, whose
# bound never beats the V-ranked collector, so `client run` acts with that collector),
# by V, then by z_e (the nearest train variant's collector). Then switching among the top
# 2, 3, 5 and all collectors (kappa the lower bound's weight at each state: 1, 0), which
# acts with collectors' own networks only; then ascent
# over mixtures of the top collectors (their own networks too); then ascent through the
# decoder. So validation can choose not to adapt, or only to pick.
PROBE_ONLY = AdaptSettings(kappa=0.0, radius=0.0, steps=0, lr=0.01, act="probe")
PICK_ONLY = AdaptSettings(kappa=0.0, radius=0.0, steps=0, lr=0.01)
# Picking by z_e instead of V: the own collector of the nearest train variant
# (docs/learner.md, pandr-c item 9); one collector's own network, as pick-only.
NEAREST = AdaptSettings(kappa=0.0, radius=0.0, steps=0, lr=0.01, act="nearest")
# Picking by a world model's rollouts (pandr-cm only, `grid_for`): one collector's own
# network, as pick-only.
ROLLOUT = AdaptSettings(kappa=0.0, radius=0.0, steps=0, lr=0.01, act="rollout")
ALL_COLLECTORS = 1000  # a pool larger than any dataset's collectors: all of them
SWITCHING: tuple[AdaptSettings, ...] = tuple(
    AdaptSettings(kappa, 0.0, 0, 0.01, act="switching", pool=size)
    for size, kappa in itertools.product((2, 3, 5, ALL_COLLECTORS), (1.0, 0.0))
)
# Ascent over the mixture weights of the top 2, 3 or 5 collectors (acts with their own
# networks; lr is the most a step moves a weight): after switching, before the decoder.
# Then V at the mixed actions' encoding for the pools and lr where it moved on validation
# (docs/learner.md, "Encoded mixtures"); each such /adapt encodes the pool's segments at
# every step, seconds where interpolation takes milliseconds, so not the whole product.
MIXTURE: tuple[AdaptSettings, ...] = tuple(
    AdaptSettings(kappa, 0.0, steps, lr, act="mixture", pool=size)
    for size, kappa, steps, lr in itertools.product((2, 3, 5), (1.0, 0.0), (20, 100), (0.01, 0.05))
) + tuple(
    AdaptSettings(0.0, 0.0, steps, 0.05, act="mixture", pool=size, embedding="encoded")
    for size, steps in itertools.product((2, 3), (20, 100))
)
GRID: tuple[AdaptSettings, ...] = (
    PROBE_ONLY,
    PICK_ONLY,
    NEAREST,
    ROLLOUT,
    *SWITCHING,
    *MIXTURE,
    *(
        AdaptSettings(kappa, radius, steps, lr)
        for kappa, radius, steps, lr in itertools.product(
            (2.0, 1.0, 0.5, 0.0), (0.25, 0.5, 1.0, 2.0), (20, 100), (0.01, 0.1)
        )
    ),
)

# A small grid for `make demo`'s time budget: one setting of each kind, the kinds' settings
# that validation chose on the `bench` data (docs/learner.md), most conservative first.
SMALL_GRID: tuple[AdaptSettings, ...] = (
    PROBE_ONLY,
    PICK_ONLY,
    NEAREST,
    ROLLOUT,
    AdaptSettings(1.0, 0.0, 0, 0.01, act="switching", pool=3),
    AdaptSettings(0.0, 0.0, 20, 0.05, act="mixture", pool=2),
    AdaptSettings(2.0, 0.25, 100, 0.1),
)
GRIDS: dict[str, tuple[AdaptSettings, ...]] = dict(
    zip(TUNING_GRIDS, (GRID, SMALL_GRID), strict=True)
)


@dataclass
class Fold:
    """One validation model: trained without `variants` and their collectors."""

    variants: list[int]
    excluded_policies: list[int]
    model: int


@dataclass
class TuningResult:
    domain: str
    folds: list[Fold]
    chosen: AdaptSettings
    scores: list[dict[str, Any]] = field(default_factory=list)
    episodes: int = 0

    @property
    def validation_variants(self) -> list[int]:
        return [v for fold in self.folds for v in fold.variants]

    def to_json(self) -> dict[str, Any]:
        return {
            **asdict(self),
            "validation_variants": self.validation_variants,
            "chosen": asdict(self.chosen),
        }


def validation_folds(
    domain: str, folds: int = FOLDS, share: float = VALIDATION_SHARE
) -> list[list[int]]:
    """Up to `folds` disjoint blocks of about `share` of the ordered train variants: the
    grid's last block, its first, then its middle (never a test variant)."""
    train = sorted(get_domain(domain).train_variants)
    size = max(1, round(len(train) * share))
    middle = (len(train) - size) // 2
    blocks: list[list[int]] = []
    for start in (len(train) - size, 0, middle)[:folds]:
        block = train[start : start + size]
        if not any(set(block) & set(other) for other in blocks):
            blocks.append(block)
    return blocks


def validation_variants(domain: str, folds: int = FOLDS) -> list[int]:
    """Every held-out variant of `validation_folds`, fold by fold."""
    return [v for block in validation_folds(domain, folds) for v in block]


def held_out_collectors(
    api: PandrClient, domain: str, dataset: str, variants: Sequence[int]
) -> list[int]:
    """Policy ids of the dataset's policies that know a held-out variant: the collectors
    trained there, their PPO snapshots, and the mixtures with such a collector as member."""
    held = set(variants)
    prefix = f"{dataset}/"
    ids = []
    for row in api.list_policies(domain):
        if not (row.get("name") or "").startswith(prefix):
            continue
        stats = row.get("stats") or {}
        members = set(stats.get("members") or ()) if stats.get("role") == "mixture" else set()
        if row["variant"] in held or members & held:
            ids.append(row["id"])
    return sorted(ids)


def score_settings(
    api: PandrClient,
    model: dict[str, Any],
    variants: Sequence[int],
    grid: Sequence[AdaptSettings],
    episodes: int,
    seed: int,
    on_variant: Callable[[int], None] | None = None,
    probes: int = PROBES,
) -> tuple[list[dict[str, Any]], int]:
    """Mean return over `variants` x `probes` cases of acting with each setting's answer;
    the rows (`returns` per case, variant-major), and the evaluation episodes spent."""
    domain = model["domain"]
    allowed = set(get_domain(domain).train_variants)
    decoder = fetch_decoder(api, model)
    returns: dict[int, list[float]] = {i: [] for i in range(len(grid))}
    spent = 0
    for variant in variants:
        if variant not in allowed:
            raise ValueError(f"validation: variant {variant} is not a train variant of {domain}")
        for probe in range(probes):
            per_setting, used = _score_variant(
                api, model, decoder, variant, grid, episodes, seed, probe
            )
            spent += used
            for i, value in enumerate(per_setting):
                returns[i].append(value)
        if on_variant is not None:
            on_variant(variant)
    return score_rows(grid, [returns[i] for i in range(len(grid))]), spent


def grid_for(grid: Sequence[AdaptSettings], algorithm: str) -> tuple[AdaptSettings, ...]:
    """`grid` without act "rollout" for an algorithm that trains no world model."""
    if algorithm in WORLD_MODEL_ALGORITHMS:
        return tuple(grid)
    return tuple(setting for setting in grid if setting.act != "rollout")


def tune(
    api: PandrClient,
    domain: str,
    dataset: str,
    train: Callable[[dict[str, Any]], dict[str, Any]],
    *,
    folds: int = FOLDS,
    episodes: int = 3,
    seed: int = 0,
    probes: int = PROBES,
    on_variant: Callable[[int], None] | None = None,
    grid: Sequence[AdaptSettings] = GRID,
) -> TuningResult:
    """Train a validation model per fold with `train(config)` (config: what it leaves out),
    score `grid` on the fold's variants with it, and choose over every fold's cases."""
    done: list[Fold] = []
    returns: list[list[float]] = [[] for _ in grid]
    spent = 0
    for block in validation_folds(domain, folds):
        excluded = held_out_collectors(api, domain, dataset, block)
        model = train({"exclude_variants": block, "exclude_policies": excluded})
        rows, used = score_settings(
            api, model, block, grid, episodes, seed, on_variant=on_variant, probes=probes
        )
        done.append(Fold(block, excluded, model["id"]))
        spent += used
        for i, row in enumerate(rows):
            returns[i].extend(row["returns"])
    scores = score_rows(grid, returns)
    return TuningResult(domain, done, choose(scores, grid), scores, spent)


def score_rows(
    grid: Sequence[AdaptSettings], returns: Sequence[list[float]]
) -> list[dict[str, Any]]:
    """One row per setting: its fields, its returns per case and their mean."""
    return [
        {**asdict(setting), "mean_return": float(np.mean(cases)), "returns": cases}
        for setting, cases in zip(grid, returns, strict=True)
    ]


def _score_variant(
    api: PandrClient,
    model: dict[str, Any],
    decoder,
    variant: int,
    grid: Sequence[AdaptSettings],
    episodes: int,
    seed: int,
    probe: int = 0,
) -> tuple[list[float], int]:
    domain = model["domain"]

    def make():
        return make_env(domain, variant)

    seeds = [seed * 1000 + 500 + 50 * probe + i for i in range(episodes)]
    probes = [
        row
        for row in training_collectors(api, model)
        if row["id"] in set(model["config"]["policy_ids"])
    ]
    probe_row = probes[np.random.default_rng([seed + variant, probe]).integers(len(probes))]
    probe_actor = collector_actor(api, probe_row)
    incumbent = (probe_actor, probe_row["id"])  # the incumbent rule, as `client run` applies it
    context = rollout.probe(make, probe_actor, 50, seed=seed * 1000 + variant + 100 * probe)
    inferred = api.infer_context(model["id"], context, domain=domain)
    z_e = inferred["z_e"]
    states = rollout.initial_states(make, seeds[:8])
    options = RunOptions(select="predicted", seed=seed)
    cache: dict[tuple, float] = {}
    actors: dict[int, Any] = {}
    scores = []
    for setting in grid:
        answer = api.adapt(
            model["id"],
            states,
            **probe_of(setting.act, inferred, context),
            domain=domain,
            steps=setting.steps,
            lr=setting.lr,
            kappa=setting.kappa,
            radius=setting.radius,
            init="policies",
            seed=seed,
            incumbent=probe_row["id"],
            **server_act(setting.act, setting.pool, setting.embedding),
        )
        switching = (
            _switching(api, model, answer, z_e, setting, actors)
            if setting.act == "switching"
            else None
        )
        probe_only = (probe_actor, probe_row["id"]) if setting.act == "probe" else None
        choice = choose_policy(
            api, make, decoder, answer, options, switching, probe_only, incumbent
        )
        key = _acting_key(choice, answer, setting)
        if key not in cache:
            cache[key] = float(np.mean(rollout.evaluate(make, choice.policy, seeds)))
        scores.append(cache[key])
    return scores, len(cache) * len(seeds)


def _switching(
    api: PandrClient,
    model: dict[str, Any],
    answer: dict[str, Any],
    z_e: Any,
    setting: AdaptSettings,
    actors: dict[int, Any],
) -> SwitchingPolicy:
    members = []
    for row in pool(answer["policies"], setting.pool):
        if row["policy"] not in actors:
            actors[row["policy"]] = collector_actor(api, api.get_policy(row["policy"]))
        members.append(Member(row["policy"], np.asarray(row["z_pi"]), actors[row["policy"]]))
    return SwitchingPolicy(fetch_value(api, model), np.asarray(z_e), members, setting.kappa)


def _acting_key(choice, answer: dict[str, Any], setting: AdaptSettings) -> tuple:
    """Settings that act identically share one set of rollouts."""
    if choice.acted_with in ("collector", "nearest", "rollout", "probe"):  # one collector's own
        return (choice.acting_policy,)
    if choice.acted_with == "switching":
        members = tuple(m.policy_id for m in choice.policy.members)
        return ("switching", members, setting.kappa)
    if choice.acted_with == "mixture":
        return mixture_key(answer["mixture"])
    return tuple(np.round(answer["z_pi"], 6))


def choose(rows: Sequence[dict[str, Any]], grid: Sequence[AdaptSettings]) -> AdaptSettings:
    """The one-standard-error rule (Breiman et al., 1984): the earliest (most conservative)
    setting whose mean return is within one standard error of the best's, the error that
    of the paired differences over the validation cases. The best of 70-odd noisy means is
    biased upwards; a less conservative setting must beat the others by more than the
    noise to be chosen. A setting whose mean is below an earlier (more conservative) one's
    is never chosen: its paired gap to the best may be noisy enough to pass where the
    earlier, better one's does not (docs/learner.md, pandr-c item 4)."""
    best = max(range(len(rows)), key=lambda i: (rows[i]["mean_return"], -i))
    top = np.asarray(rows[best]["returns"], dtype=np.float64)
    earlier = -np.inf
    for i, row in enumerate(rows):
        if row["mean_return"] < earlier:
            continue
        earlier = row["mean_return"]
        gap = top - np.asarray(row["returns"], dtype=np.float64)
        error = gap.std(ddof=1) / np.sqrt(gap.size) if gap.size > 1 else 0.0
        if gap.mean() <= error:
            return grid[i]
    return grid[best]
