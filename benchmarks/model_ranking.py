"""Does ranking collectors by rollouts in a learned, context-conditioned dynamics model pick
better collectors than pandr-c's value function V? spaceship-charge, held-out train
variants only.

For each of `client tune`'s validation folds (held-out blocks {12,13,14}, {0,1,2},
{6,7,8}) an ensemble of `--members` models is fitted on the dataset's episodes in the other
train variants, by the collectors not trained on a held-out variant. A model is a
permutation-invariant set encoder (an MLP per transition (s, a, s' - s), then the mean,
then a linear map to z_e) and a dynamics MLP f(s, a, z_e) -> normalised s' - s, trained
jointly: each batch item takes one episode of a variant as context and predicts
transitions of other episodes of the same variant.

In each held-out variant, `--probes` probes (a seeded random dataset episode there by a
random allowed collector) give z_e. Every allowed collector's deterministic policy then
rolls out in the model from the start state (2.5, 0.2) for at most 50 steps (the members'
predicted deltas averaged), and the collector with the highest predicted return is picked.
Its score is its realised return in the variant: the mean `episode_return` of its 20
dataset episodes there. Per case also: Spearman between predicted and realised returns
over the allowed collectors, the perfect pick, the blind pick (mean of the collectors),
and the one-step prediction error on the variant's other transitions.

End modes (`--ends`):

- `rules`: the env's own termination and final reward (shared.domains.spaceship's
  `end_reason` and exp(-3 |pos - door|)) applied to the predicted positions. This assumes
  the reward and the termination are known and do not depend on the variant (true here:
  only the charge angle varies).
- `learned`: a head per member predicts, from (s, a, z_e), the probability that the step
  ends the episode (door, wall or charge) and the final reward if it does; the return is
  the expected one under those probabilities. Only the 50-step limit is taken as known.

The V-ranked pick ('decoded' at 0 steps of the project's own tuning, read from
`--cells`) used its own probes, so it is compared by fold and overall means only
(`v_pick_tuning`); `--paired-v` below asks V on the same probes. With
`--mixture-episodes` > 0, the best mixture of the model's top two collectors (weights 0 to
1 in steps of 0.25, chosen by model rollouts) and the top pick alone also run in the real
env of the held-out variant on the same seeded episodes.

Paired V (`--paired-v URL`): no model is fitted. The script reads `--output`'s cases,
and for each asks a pandr server at URL (serving a copy of the data dir the tuning's
validation models live in) for V's pick on the case's own probe episode: the fold's
validation model (`value.folds[*].model` of the `--cells` tuning line) infers z_e from
the probe's transitions (its first 50 steps: obs, act, reward, next obs) with
`/infer-context`, and `/adapt` with `steps=0`, `init="policies"`, `act="decoded"`,
kappa 0 and radius 0 (the tuning's pick-only setting) from the env's initial states
answers `ranked`, the collector V values highest (a policy id among the model's
`policy_ids`: the allowed collectors). Per case, `v_pick_paired` is that collector and
its realised return, scored as the model pick is (its mean dataset `episode_return` in the
variant); `v_rule_paired` is what the tuning's pick-only setting acts with, the incumbent
rule applied (the probe collector kept where `/adapt`'s `incumbent.confident` is false).
The summary adds, per end mode, fold and overall, their means and the paired difference
model_pick - v_pick_paired (and - v_rule_paired) with a 95% percentile bootstrap CI over
the cases (numpy seeded by `--seed`, `--bootstrap` resamples); the file is rewritten with
the old fields kept.

No test variant (>= 15) or test collector is read: the queries select train variants and
collectors trained on train variants only, and a paired V answer naming any other
collector is an error.

    python -m benchmarks.model_ranking --db /work/data/ss/pandr.sqlite3 \\
        --output benchmarks/results/model-ranking-spaceship-charge-bench.json
    python -m benchmarks.model_ranking --db /work/data/ss/pandr.sqlite3 \\
        --output benchmarks/results/model-ranking-spaceship-charge-bench.json \\
        --paired-v http://127.0.0.1:8711
"""

from __future__ import annotations

import argparse
import json
import math
import sqlite3
import time
from collections.abc import Callable, Sequence
from contextlib import closing
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from scipy.stats import spearmanr, trim_mean
from torch import nn

from client.api import PandrClient
from client.rollout import initial_states
from server.learning.world_model import mlp
from server.store.arrays import decode_floats
from shared.domains import get_domain, make_env
from shared.domains.spaceship import (
    EPISODE_LENGTH,
    REWARD_DECAY,
    START,
    distance_to_door,
    end_reason,
)
from shared.policy import ActorMixture, actor_from_safetensors

DOMAIN = "spaceship-charge"
FOLDS = ((12, 13, 14), (0, 1, 2), (6, 7, 8))
TUNE_PREFIX = "tune|spaceship-charge-bench|pandr-c|bench|folds|"
MIX_WEIGHTS = (1.0, 0.75, 0.5, 0.25, 0.0)  # weight of the top pick; ties keep the first
Policy = Callable[[np.ndarray], np.ndarray]


@dataclass
class Data:
    """Episodes of the train variants: per-episode arrays and metadata."""

    obs: list[np.ndarray]
    act: list[np.ndarray]
    variant: np.ndarray
    policy: np.ndarray
    returns: np.ndarray
    ids: np.ndarray  # episode ids in the database


@dataclass
class Batch:
    ctx: torch.Tensor  # (B, L, 6) normalised (s, a, ds)
    mask: torch.Tensor  # (B, L)
    x: torch.Tensor  # (B, M, 4) normalised (s, a)
    y: torch.Tensor  # (B, M, 2) normalised ds
    weight: torch.Tensor  # (B, M): 0 where the target is in the context episode
    done: torch.Tensor  # (B, M) the step ends the episode before the time limit
    done_w: torch.Tensor  # (B, M) 0 for the last step of a 50-step episode (reason unknown)
    reward: torch.Tensor  # (B, M) the final reward (where the step is the last)
    last: torch.Tensor  # (B, M)


# ---------------------------------------------------------------- data


def train_variants() -> list[int]:
    variants = sorted(int(v) for v in get_domain(DOMAIN).train_variants)
    if max(variants) >= 15:
        raise RuntimeError("train variants must lie below 15")
    return variants


def connect(db: str) -> sqlite3.Connection:
    return sqlite3.connect(f"file:{db}?mode=ro", uri=True)


def load_data(conn: sqlite3.Connection, dataset: str, variants: Sequence[int]) -> Data:
    """The dataset's episodes in `variants` by the collectors trained there."""
    marks = ",".join("?" * len(variants))
    rows = conn.execute(
        "SELECT e.variant, e.policy_id, e.length, e.episode_return, e.observations, e.actions,"
        " e.id"
        " FROM episodes e JOIN datasets d ON d.id = e.dataset_id"
        " JOIN policies p ON p.id = e.policy_id"
        f" WHERE d.name = ? AND e.variant IN ({marks}) AND p.variant IN ({marks})"
        " ORDER BY e.id",
        (dataset, *variants, *variants),
    ).fetchall()
    obs = [decode_floats(r[4], r[2] + 1, 2).astype(np.float64) for r in rows]
    act = [decode_floats(r[5], r[2], 2).astype(np.float64) for r in rows]
    return Data(
        obs,
        act,
        np.array([r[0] for r in rows]),
        np.array([r[1] for r in rows]),
        np.array([r[3] for r in rows]),
        np.array([r[6] for r in rows]),
    )


def load_collectors(
    conn: sqlite3.Connection, dataset: str, variants: Sequence[int]
) -> tuple[dict[int, Any], dict[int, int]]:
    """(policy id -> actor, policy id -> its variant) for the dataset's collectors trained
    on `variants` (snapshots left out)."""
    marks = ",".join("?" * len(variants))
    rows = conn.execute(
        "SELECT id, variant, architecture, weights FROM policies"
        f" WHERE name LIKE ? AND variant IN ({marks}) AND name NOT LIKE '%-s_'",
        (f"{dataset}/collector-v%", *variants),
    ).fetchall()
    actors = {int(r[0]): actor_from_safetensors(r[3], json.loads(r[2])) for r in rows}
    return actors, {int(r[0]): int(r[1]) for r in rows}


def realised_returns(data: Data) -> dict[tuple[int, int], float]:
    """(policy, variant) -> mean dataset return."""
    table: dict[tuple[int, int], list[float]] = {}
    for p, v, r in zip(data.policy, data.variant, data.returns, strict=True):
        table.setdefault((int(p), int(v)), []).append(float(r))
    return {k: float(np.mean(r)) for k, r in table.items()}


def tuning_cell(cells: str) -> dict[str, Any]:
    """The value of the tuning's (last) cell: its folds (variants, excluded_policies,
    model) and its settings' scores."""
    with open(cells) as f:
        lines = [json.loads(line) for line in f if TUNE_PREFIX in line]
    lines = [d for d in lines if d["key"].startswith(TUNE_PREFIX)]
    value: dict[str, Any] = lines[-1]["value"]
    return value


def v_pick_returns(cells: str) -> dict[tuple[int, ...], list[float]]:
    """The V-ranked pick's (act 'decoded', 0 steps) returns per fold, from the tuning."""
    value = tuning_cell(cells)
    setting = next(s for s in value["scores"] if s["act"] == "decoded" and s["steps"] == 0)
    per = len(setting["returns"]) // len(value["folds"])
    return {
        tuple(fold["variants"]): setting["returns"][k * per : (k + 1) * per]
        for k, fold in enumerate(value["folds"])
    }


# ---------------------------------------------------------------- transitions


@dataclass
class Table:
    """Flat transitions of a set of episodes, with normalisation and padded contexts."""

    feats: np.ndarray  # (N, 6) raw s, a, ds
    episode: np.ndarray  # (N,) index into Data
    variant: np.ndarray  # (N,)
    done: np.ndarray
    done_w: np.ndarray
    reward: np.ndarray
    last: np.ndarray


def episode_feats(data: Data, e: int) -> np.ndarray:
    obs = data.obs[e]
    return np.concatenate([obs[:-1], data.act[e], obs[1:] - obs[:-1]], axis=1)


def build_table(data: Data, episodes: Sequence[int]) -> Table:
    parts, ep, done, done_w, reward, last = [], [], [], [], [], []
    variant = data.variant[np.asarray(episodes, dtype=np.int64)]
    for e in episodes:
        f = episode_feats(data, e)
        n = len(f)
        is_last = np.arange(n) == n - 1
        parts.append(f)
        ep.append(np.full(n, e))
        last.append(is_last)
        done.append(is_last & (n < EPISODE_LENGTH))
        done_w.append(~(is_last & (n >= EPISODE_LENGTH)))
        reward.append(np.where(is_last, data.returns[e], 0.0))
    cat = np.concatenate
    lengths = [len(p) for p in parts]
    return Table(
        cat(parts),
        cat(ep),
        np.repeat(variant, lengths),
        cat(done),
        cat(done_w),
        cat(reward),
        cat(last),
    )


@dataclass
class Norm:
    mean: np.ndarray  # (6,)
    std: np.ndarray

    def apply(self, feats: np.ndarray) -> np.ndarray:
        return (feats - self.mean) / self.std


def padded_context(norm: Norm, feats: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    ctx = np.zeros((EPISODE_LENGTH, 6))
    mask = np.zeros(EPISODE_LENGTH)
    n = min(len(feats), EPISODE_LENGTH)
    ctx[:n] = norm.apply(feats[:n])
    mask[:n] = 1.0
    return ctx, mask


# ---------------------------------------------------------------- model


class Member(nn.Module):
    """Set encoder -> z_e; dynamics f(s, a, z_e); optional end heads (logit, reward)."""

    def __init__(self, z_dim: int, hidden: int) -> None:
        super().__init__()
        self.encoder = mlp([6, hidden, hidden])
        self.to_z = nn.Linear(hidden, z_dim)
        self.dynamics = mlp([4 + z_dim, hidden, hidden, hidden, 2])
        self.ends = mlp([4 + z_dim, hidden // 2, hidden // 2, 2])

    def encode(self, ctx: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        h = self.encoder(ctx) * mask[..., None]
        pooled = h.sum(-2) / mask.sum(-1, keepdim=True).clamp(min=1.0)
        z: torch.Tensor = self.to_z(pooled)
        return z

    def inputs(self, x: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        return torch.cat([x, z[..., None, :].expand(*x.shape[:-1], z.shape[-1])], -1)

    def forward(self, x: torch.Tensor, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.inputs(x, z)
        return self.dynamics(h), self.ends(h)


def sample_batch(
    table: Table,
    contexts: dict[int, tuple[np.ndarray, np.ndarray]],
    norm: Norm,
    by_variant: list[np.ndarray],
    rng: np.random.Generator,
    size: int,
) -> Batch:
    """`size` items: a variant, one of its episodes as context, 64 of its transitions."""
    ctxs, masks, rows = [], [], []
    for v in rng.integers(len(by_variant), size=size):
        pool = by_variant[v]
        e = table.episode[pool[rng.integers(len(pool))]]
        ctx, mask = contexts[int(e)]
        ctxs.append(ctx)
        masks.append(mask)
        rows.append((pool[rng.integers(len(pool), size=64)], e))
    idx = np.stack([r[0] for r in rows])
    feats = norm.apply(table.feats[idx])
    weight = table.episode[idx] != np.array([r[1] for r in rows])[:, None]

    def t(a: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(np.asarray(a, dtype=np.float32))

    return Batch(
        t(np.stack(ctxs)),
        t(np.stack(masks)),
        t(feats[..., :4]),
        t(feats[..., 4:]),
        t(weight),
        t(table.done[idx]),
        t(table.done_w[idx] & weight),
        t(table.reward[idx]),
        t(table.last[idx] & weight),
    )


def loss_of(member: Member, batch: Batch) -> torch.Tensor:
    z = member.encode(batch.ctx, batch.mask)
    pred, ends = member(batch.x, z)
    w = batch.weight
    dyn = (((pred - batch.y) ** 2).sum(-1) * w).sum() / w.sum()
    bce = nn.functional.binary_cross_entropy_with_logits(ends[..., 0], batch.done, reduction="none")
    done = (bce * batch.done_w).sum() / batch.done_w.sum()
    rew = ((torch.sigmoid(ends[..., 1]) - batch.reward) ** 2 * batch.last).sum()
    return dyn + done + rew / batch.last.sum().clamp(min=1.0)


@dataclass
class FoldData:
    """A fold's training transitions, their normalisation and each episode's context."""

    table: Table
    norm: Norm
    contexts: dict[int, tuple[np.ndarray, np.ndarray]]


def train_member(fold: FoldData, variants: Sequence[int], seed: int, args: Any) -> Member:
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    member = Member(args.z_dim, args.hidden)
    table = fold.table
    by_variant = [np.flatnonzero(table.variant == v) for v in variants]
    opt = torch.optim.Adam(member.parameters(), lr=args.lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, args.steps)
    losses: list[float] = []
    for step in range(1, args.steps + 1):
        batch = sample_batch(table, fold.contexts, fold.norm, by_variant, rng, args.batch)
        loss = loss_of(member, batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        losses.append(loss.item())
        if step % 1000 == 0 or step == args.steps:
            print(f"    member {seed}: step {step} loss {np.mean(losses[-500:]):.4f}", flush=True)
    member.eval()
    return member


# ---------------------------------------------------------------- ensemble use


@dataclass
class Ensemble:
    members: list[Member]
    norm: Norm

    def encode(self, feats: np.ndarray) -> list[torch.Tensor]:
        ctx, mask = padded_context(self.norm, feats)
        c = torch.as_tensor(ctx[None], dtype=torch.float32)
        m = torch.as_tensor(mask[None], dtype=torch.float32)
        with torch.no_grad():
            return [member.encode(c, m)[0] for member in self.members]

    def step(
        self, zs: list[torch.Tensor], s: np.ndarray, a: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Mean predicted ds (raw units), end probability and final reward over members."""
        x = (np.concatenate([s, a], 1) - self.norm.mean[:4]) / self.norm.std[:4]
        xt = torch.as_tensor(x[None], dtype=torch.float32)
        ds, p, r = [], [], []
        with torch.no_grad():
            for member, z in zip(self.members, zs, strict=True):
                pred, ends = member(xt, z[None])
                ds.append(pred[0].numpy())
                p.append(torch.sigmoid(ends[0, :, 0]).numpy())
                r.append(torch.sigmoid(ends[0, :, 1]).numpy())
        delta = np.mean(ds, 0) * self.norm.std[4:] + self.norm.mean[4:]
        return delta, np.mean(p, 0), np.mean(r, 0)


def act_all(policies: Sequence[Any], s: np.ndarray) -> np.ndarray:
    return np.stack(
        [np.asarray(pol.act(s[i : i + 1]), dtype=np.float64)[0] for i, pol in enumerate(policies)]
    )


def rollout(
    model: Ensemble, zs: list[torch.Tensor], policies: Sequence[Any], ends: str
) -> np.ndarray:
    """Predicted return of each policy (deterministic actions) from START in the model."""
    n = len(policies)
    s = np.tile(np.asarray(START, dtype=np.float64), (n, 1))
    alive = np.ones(n)
    ret = np.zeros(n)
    for t in range(1, EPISODE_LENGTH + 1):
        a = np.clip(act_all(policies, s), -3.0, 3.0)
        delta, p, r = model.step(zs, s, a)
        s = s + delta
        if ends == "rules":
            for i in np.flatnonzero(alive):
                if end_reason(float(s[i, 0]), float(s[i, 1]), t) is not None:
                    ret[i] = math.exp(-REWARD_DECAY * distance_to_door(*map(float, s[i])))
                    alive[i] = 0.0
        else:
            p = np.ones(n) if t == EPISODE_LENGTH else p
            ret += alive * p * r
            alive = alive * (1.0 - p)
        if not alive.any():
            break
    return ret


def one_step_error(model: Ensemble, zs: list[torch.Tensor], feats: np.ndarray) -> dict[str, float]:
    """RMSE of the predicted ds (position units) and its fraction of the variance."""
    delta, _, _ = model.step(zs, feats[:, :2], feats[:, 2:4])
    err = delta - feats[:, 4:]
    return {
        "rmse": float(np.sqrt((err**2).sum(1).mean())),
        "fvu": float((err**2).sum() / ((feats[:, 4:] - feats[:, 4:].mean(0)) ** 2).sum()),
    }


# ---------------------------------------------------------------- evaluation


def spearman(x: np.ndarray, y: np.ndarray) -> float | None:
    if np.ptp(x) == 0 or np.ptp(y) == 0:
        return None
    return float(spearmanr(x, y).statistic)


def pick_probes(
    data: Data, v: int, allowed: Sequence[int], n: int, rng: np.random.Generator
) -> list[int]:
    """`n` distinct dataset episodes in `v` by random allowed collectors."""
    chosen: list[int] = []
    while len(chosen) < n:
        p = allowed[int(rng.integers(len(allowed)))]
        pool = np.flatnonzero((data.variant == v) & (data.policy == p))
        e = int(pool[rng.integers(len(pool))])
        if e not in chosen:
            chosen.append(e)
    return chosen


def real_return(policy: Any, v: int, seeds: Sequence[int]) -> list[float]:
    env = make_env(DOMAIN, variant=v)
    out = []
    for seed in seeds:
        obs, _ = env.reset(seed=int(seed))
        total, done = 0.0, False
        while not done:
            obs, r, term, trunc, _ = env.step(np.asarray(policy.act(obs[None]))[0])
            total += float(r)
            done = term or trunc
        out.append(total)
    env.close()
    return out


def mixture_case(
    model: Ensemble,
    zs: list[torch.Tensor],
    actors: list[Any],
    v: int,
    seeds: Sequence[int],
    ends: str,
) -> dict[str, Any]:
    """Best top-2 mixture by model rollouts, and it and the top pick in the real env."""
    first = actors[0].config
    low, high = np.asarray(first.action_low), np.asarray(first.action_high)
    mixes = [ActorMixture(actors, [w, 1.0 - w], low, high) for w in MIX_WEIGHTS]
    predicted = rollout(model, zs, mixes, ends)
    best = int(np.argmax(predicted))
    mix_real = real_return(mixes[best], v, seeds)
    top_real = mix_real if best == 0 else real_return(actors[0], v, seeds)
    return {
        "weight_top1": MIX_WEIGHTS[best],
        "predicted": predicted.tolist(),
        "mixture_real": float(np.mean(mix_real)),
        "top1_real": float(np.mean(top_real)),
    }


def evaluate_case(
    model: Ensemble,
    data: Data,
    probe: int,
    v: int,
    allowed: list[int],
    ctx: dict[str, Any],
) -> dict[str, Any]:
    zs = model.encode(episode_feats(data, probe))
    actors = [ctx["collectors"][p] for p in allowed]
    predicted = rollout(model, zs, actors, ctx["ends"])
    realised = np.array([ctx["realised"][(p, v)] for p in allowed])
    order = np.argsort(-predicted, kind="stable")
    others = [
        int(e)
        for e in np.flatnonzero((data.variant == v) & np.isin(data.policy, allowed))
        if e != probe
    ]
    case = {
        "variant": v,
        "probe_episode_index": probe,
        "probe_policy": int(data.policy[probe]),
        "pick": allowed[int(order[0])],
        "model_pick": float(realised[order[0]]),
        "perfect_pick": float(realised.max()),
        "blind_pick": float(realised.mean()),
        "spearman": spearman(predicted, realised),
        "predicted": dict(zip(map(str, allowed), predicted.tolist(), strict=True)),
        "one_step": one_step_error(
            model, zs, np.concatenate([episode_feats(data, e) for e in others])
        ),
    }
    if ctx["mixture_seeds"]:
        top2 = [actors[int(order[0])], actors[int(order[1])]]
        case["mixture"] = mixture_case(model, zs, top2, v, ctx["mixture_seeds"][v], ctx["ends"])
    return case


def fit_fold(data: Data, block: Sequence[int], excluded: set[int], args: Any) -> Ensemble:
    variants = [v for v in train_variants() if v not in block]
    episodes = [
        e
        for e in range(len(data.variant))
        if data.variant[e] in variants and data.policy[e] not in excluded
    ]
    table = build_table(data, episodes)
    norm = Norm(table.feats.mean(0), table.feats.std(0) + 1e-6)
    contexts = {e: padded_context(norm, episode_feats(data, e)) for e in episodes}
    fold = FoldData(table, norm, contexts)
    fold_seed = args.seed * 1000 + block[0]
    members = [train_member(fold, variants, fold_seed + k, args) for k in range(args.members)]
    return Ensemble(members, norm)


def run_fold(data: Data, block: Sequence[int], args: Any, shared: dict[str, Any]) -> list[Any]:
    excluded = {p for p, c in shared["policy_variant"].items() if c in block}
    allowed = sorted(p for p in shared["collectors"] if p not in excluded)
    t0 = time.time()
    model = fit_fold(data, block, excluded, args)
    print(
        f"fold {list(block)}: {args.members} members fitted in {time.time() - t0:.0f}s", flush=True
    )
    cases = []
    for ends in args.ends:
        ctx = {**shared, "ends": ends}
        for v in block:
            rng = np.random.default_rng([args.seed, v, 1])
            for probe in pick_probes(data, v, allowed, args.probes, rng):
                case = evaluate_case(model, data, probe, v, allowed, ctx)
                cases.append({"ends": ends, "fold": list(block), **case})
                print(
                    f"  {ends} v{v} probe p{case['probe_policy']}: pick p{case['pick']} "
                    f"{case['model_pick']:.3f} perfect {case['perfect_pick']:.3f} "
                    f"rho {case['spearman']}",
                    flush=True,
                )
    return cases


# ---------------------------------------------------------------- paired V


def probe_context(conn: sqlite3.Connection, data: Data, e: int) -> dict[str, np.ndarray]:
    """The probe episode's first `EPISODE_LENGTH` transitions as /infer-context's context."""
    length, blob = conn.execute(
        "SELECT length, rewards FROM episodes WHERE id = ?", (int(data.ids[e]),)
    ).fetchone()
    n = min(int(length), EPISODE_LENGTH)
    obs = data.obs[e]
    return {
        "observations": obs[:n],
        "actions": data.act[e][:n],
        "rewards": decode_floats(blob, int(length), None).astype(np.float64)[:n],
        "next_observations": obs[1 : n + 1],
    }


def paired_v_case(
    api: PandrClient,
    model: int,
    case: dict[str, Any],
    context: dict[str, np.ndarray],
    allowed: set[int],
    realised: dict[tuple[int, int], float],
    seeds: Sequence[int],
) -> dict[str, Any]:
    """V's pick (the `ranked` collector of /adapt at 0 steps) on the case's own probe, and
    what the tuning's pick-only setting acts with (the incumbent rule applied)."""
    v = int(case["variant"])
    z_e = api.infer_context(model, context, domain=DOMAIN)["z_e"]
    states = initial_states(lambda: make_env(DOMAIN, variant=v), seeds)
    answer = api.adapt(
        model,
        states,
        z_e=z_e,
        domain=DOMAIN,
        steps=0,
        lr=0.01,
        kappa=0.0,
        radius=0.0,
        init="policies",
        seed=0,
        incumbent=int(case["probe_policy"]),
        act="decoded",
    )
    ranked = answer["ranked"]
    pick = int(ranked["policy"])
    offered = {int(row["policy"]) for row in answer["policies"]}
    if pick not in allowed or not offered <= allowed:
        raise RuntimeError(f"model {model} ranked a collector outside the allowed: {offered}")
    rule = answer["incumbent"]
    acted = pick if rule["confident"] else int(case["probe_policy"])
    return {
        "v_pick_paired": {
            "policy": pick,
            "return": realised[(pick, v)],
            "predicted": float(ranked["predicted_value"]),
        },
        "v_rule_paired": {
            "policy": acted,
            "return": realised[(acted, v)],
            "kept_probe": not rule["confident"],
            "gain": float(rule["gain"]),
        },
    }


def run_paired(args: argparse.Namespace) -> None:
    """Add V's paired pick to `--output`'s cases and its paired comparison to the summary."""
    start = time.time()
    with open(args.output) as f:
        result = json.load(f)
    models = {tuple(f["variants"]): int(f["model"]) for f in tuning_cell(args.cells)["folds"]}
    variants = train_variants()
    api = PandrClient(args.paired_v)
    with closing(connect(args.db)) as conn:
        data = load_data(conn, args.dataset, variants)
        _, policy_variant = load_collectors(conn, args.dataset, variants)
        if data.variant.max() >= 15 or max(policy_variant.values()) >= 15:
            raise RuntimeError("a test variant or test collector was loaded")
        realised = realised_returns(data)
        answers: dict[int, dict[str, Any]] = {}  # probe episode -> answer (same per end mode)
        for case in result["cases"]:
            block = tuple(case["fold"])
            e, v = int(case["probe_episode_index"]), int(case["variant"])
            if int(data.variant[e]) != v or int(data.policy[e]) != case["probe_policy"]:
                raise RuntimeError(f"probe episode {e} is not the case's: {case}")
            allowed = {p for p, c in policy_variant.items() if c not in block}
            if e not in answers:
                probes = [c for c in result["cases"] if c["ends"] == case["ends"]]
                k = [int(c["probe_episode_index"]) for c in probes if c["variant"] == v].index(e)
                seeds = [args.seed * 1000 + 500 + 50 * k + i for i in range(3)]
                answers[e] = paired_v_case(
                    api,
                    models[block],
                    case,
                    probe_context(conn, data, e),
                    allowed,
                    realised,
                    seeds,
                )
            case.update(answers[e])
            pick = case["v_pick_paired"]
            print(
                f"  {case['ends']} v{v} probe p{case['probe_policy']}: model p{case['pick']} "
                f"{case['model_pick']:.3f}, V p{pick['policy']} {pick['return']:.3f}",
                flush=True,
            )
    api.close()
    v_pick = v_pick_returns(args.cells)
    result["summary"] = summarise(result["cases"], v_pick, args.seed, args.bootstrap)
    result["v_pick_paired_note"] = (
        "v_pick_paired: /adapt's ranked collector (steps 0, init policies, act decoded, kappa "
        "0, radius 0) of the fold's validation model on the case's own probe episode, scored "
        "by its mean dataset return in the variant as model_pick is; v_rule_paired: what the "
        "tuning's pick-only setting acts with (the probe collector where the incumbent rule "
        "is not confident); paired_difference*: model_pick minus it, mean and 95% percentile "
        "bootstrap CI over the cases"
    )
    result["paired_config"] = {
        "url": args.paired_v,
        "cells": args.cells,
        "models": {"-".join(map(str, b)): m for b, m in models.items()},
        "bootstrap": args.bootstrap,
        "seed": args.seed,
        "wall_s": time.time() - start,
    }
    with open(args.output, "w") as f:
        json.dump(result, f, indent=1)
    print_table(result["summary"])


# ---------------------------------------------------------------- summary


def stats(values: Sequence[float | None]) -> dict[str, float | None]:
    x = np.array([v for v in values if v is not None], dtype=np.float64)
    if not len(x):
        return {"mean": None, "iqm": None, "n": 0}
    return {"mean": float(x.mean()), "iqm": float(trim_mean(x, 0.25)), "n": int(len(x))}


def bootstrap_mean(
    values: Sequence[float], seed: int, resamples: int
) -> dict[str, float | list[float] | int | None]:
    """Mean and 95% percentile bootstrap CI of the mean (seeded numpy)."""
    x = np.asarray(values, dtype=np.float64)
    if not len(x):
        return {"mean": None, "ci95": None, "n": 0}
    rng = np.random.default_rng(seed)
    means = x[rng.integers(len(x), size=(resamples, len(x)))].mean(1)
    low, high = np.percentile(means, [2.5, 97.5])
    return {"mean": float(x.mean()), "ci95": [float(low), float(high)], "n": int(len(x))}


def summarise(
    cases: list[dict[str, Any]],
    v_pick: dict[tuple[int, ...], list[float]],
    seed: int = 0,
    resamples: int = 10_000,
) -> Any:
    out: dict[str, Any] = {}
    for ends in sorted({c["ends"] for c in cases}):
        per: dict[str, Any] = {}
        present = [b for b in FOLDS if any(tuple(c["fold"]) == b for c in cases)]
        for block in [*present, None]:
            sel = [
                c
                for c in cases
                if c["ends"] == ends and (block is None or tuple(c["fold"]) == block)
            ]
            vals = [r for b in ([block] if block else present) for r in v_pick[b]]
            row = {
                k: stats([c[k] for c in sel])
                for k in ("model_pick", "perfect_pick", "blind_pick", "spearman")
            }
            row["v_pick_tuning"] = stats(vals)
            row["one_step_rmse"] = stats([c["one_step"]["rmse"] for c in sel])
            if sel and "mixture" in sel[0]:
                for k in ("mixture_real", "top1_real"):
                    row[k] = stats([c["mixture"][k] for c in sel])
            if sel and "v_pick_paired" in sel[0]:
                for k in ("v_pick_paired", "v_rule_paired"):
                    row[k] = stats([c[k]["return"] for c in sel])
                    row[f"paired_difference_{k}"] = bootstrap_mean(
                        [c["model_pick"] - c[k]["return"] for c in sel], seed, resamples
                    )
            per["overall" if block is None else "-".join(map(str, block))] = row
        out[ends] = per
    return out


def print_table(summary: dict[str, Any]) -> None:
    keys = ("model_pick", "v_pick_tuning", "perfect_pick", "blind_pick", "spearman")
    extra = ("mixture_real", "top1_real", "one_step_rmse", "v_pick_paired", "v_rule_paired")
    for ends, per in summary.items():
        print(f"ends={ends}: fold " + " ".join(k for k in keys + extra if k in per["overall"]))
        for name, row in per.items():
            cells = [row[k]["mean"] for k in keys + extra if k in row]
            line = " ".join("-" if c is None else f"{c:.3f}" for c in cells)
            for k in ("v_pick_paired", "v_rule_paired"):
                d = row.get(f"paired_difference_{k}")
                if d and d["mean"] is not None:
                    low, high = d["ci95"]
                    line += f" | model - {k} {d['mean']:+.3f} [{low:+.3f}, {high:+.3f}]"
            print(f"  {name}: {line}")


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--db", required=True, help="the pandr SQLite file (opened read-only)")
    p.add_argument("--dataset", default="spaceship-charge-bench")
    p.add_argument("--cells", default="/work/runs/bench-ss/cells.jsonl")
    p.add_argument("--output", required=True)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--members", type=int, default=3)
    p.add_argument("--steps", type=int, default=4000)
    p.add_argument("--batch", type=int, default=32)
    p.add_argument("--hidden", type=int, default=128)
    p.add_argument("--z-dim", type=int, default=8)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--probes", type=int, default=3)
    p.add_argument("--ends", nargs="+", default=["rules", "learned"], choices=["rules", "learned"])
    p.add_argument("--mixture-episodes", type=int, default=10)
    p.add_argument("--folds", type=int, default=len(FOLDS), help="the first N folds only")
    p.add_argument(
        "--paired-v",
        metavar="URL",
        help="fit nothing: add V's pick on each case's own probe, asked of the pandr server "
        "at URL, to --output's cases and rewrite it",
    )
    p.add_argument("--bootstrap", type=int, default=10_000, help="paired-V CI resamples")
    return p.parse_args(argv)


def main(argv: Sequence[str] | None = None) -> None:
    args = parse_args(argv)
    if args.paired_v:
        run_paired(args)
        return
    torch.set_num_threads(1)
    torch.use_deterministic_algorithms(True)
    start = time.time()
    variants = train_variants()
    with closing(connect(args.db)) as conn:
        data = load_data(conn, args.dataset, variants)
        collectors, policy_variant = load_collectors(conn, args.dataset, variants)
    if data.variant.max() >= 15 or max(policy_variant.values()) >= 15:
        raise RuntimeError("a test variant or test collector was loaded")
    seeds = (
        {
            v: [
                int(s)
                for s in np.random.SeedSequence([args.seed, v, 2]).generate_state(
                    args.mixture_episodes
                )
            ]
            for v in variants
        }
        if args.mixture_episodes
        else {}
    )
    shared = {
        "collectors": collectors,
        "policy_variant": policy_variant,
        "realised": realised_returns(data),
        "mixture_seeds": seeds,
    }
    print(f"{len(data.variant)} episodes, {len(collectors)} collectors", flush=True)
    cases = [c for block in FOLDS[: args.folds] for c in run_fold(data, block, args, shared)]
    v_pick = v_pick_returns(args.cells)
    result = {
        "config": {k: v for k, v in vars(args).items()},
        "v_pick_note": "V pick = tuning setting act 'decoded', steps 0, from --cells: "
        "its own probes, so compare fold and overall means only",
        "summary": summarise(cases, v_pick, args.seed, args.bootstrap),
        "v_pick_returns": {"-".join(map(str, b)): r for b, r in v_pick.items()},
        "cases": cases,
        "wall_s": time.time() - start,
    }
    with open(args.output, "w") as f:
        json.dump(result, f, indent=1)
    print_table(result["summary"])
    print(f"wall {result['wall_s']:.0f}s", flush=True)


if __name__ == "__main__":
    main()
