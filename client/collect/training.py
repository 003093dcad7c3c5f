"""One collector's training: stable-baselines3 PPO on many envs of one variant in one process.

Returns the actor as safetensors plus its architecture JSON (shared.policy.ActorConfig)
and stats: steps, wall time, steps/s, and the mean return of the deterministic actor on
its own variant next to a random policy's (the paper's reward, over a few episodes).

With `normalize` settings the training env is wrapped in SB3's VecNormalize; the actor
then carries the frozen observation statistics and acts on raw observations, so its
evaluation here, the rollouts and everything downstream stay in raw observation space.
With `snapshots` > 0 the job also returns PPO snapshots taken along the training (at
k / (snapshots + 1) of its steps), each an actor of its own with its own evaluation. With
`starts` (an oracle's job, client/collect/oracle.py) PPO starts from the best of them on
the job's variant, and the better of the start and the fine-tuned actor is kept.
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any, cast

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.running_mean_std import RunningMeanStd
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv, VecNormalize

from client.collect.oracle import StartCandidate, best_start, keep_better
from client.collect.presets import PPOSettings, ppo_settings
from client.collect.rollout import episode_returns, run_episodes
from client.collect.seeds import EVAL_EPISODE, derive_seed
from client.collect.units import CollectorJob, CollectorResult, Snapshot
from client.collect.vec_spaceship import SpaceshipVecEnv
from shared.domains import make_env
from shared.policy import OBS_MEAN, OBS_VAR, Actor, ActorConfig, actor_to_safetensors, box_bounds


class LeanDummyVecEnv(DummyVecEnv):
    """DummyVecEnv without the per-step deepcopy of every env's info dict.

    PPO reads only `terminal_observation` and `TimeLimit.truncated` from the infos; the
    deepcopy of all of them cost more than a MuJoCo step here.
    """

    def step_wait(self) -> Any:
        infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        for index, env in enumerate(self.envs):
            obs, reward, terminated, truncated, _ = env.step(self.actions[index])
            self.buf_rews[index] = reward
            self.buf_dones[index] = terminated or truncated
            if terminated or truncated:
                infos[index]["TimeLimit.truncated"] = truncated and not terminated
                infos[index]["terminal_observation"] = obs
                obs, self.reset_infos[index] = env.reset()
            # a Box space's buffer is keyed None (SB3 annotates the keys as str)
            self.buf_obs[None][index] = obs  # type: ignore[index]
        observations = self.buf_obs[None].copy()  # type: ignore[index]
        return observations, self.buf_rews.copy(), self.buf_dones.copy(), infos


class _SigmoidTanhFunction(torch.autograd.Function):
    @staticmethod
    def forward(ctx: Any, x: torch.Tensor) -> torch.Tensor:
        y = torch.sigmoid(x * 2.0).mul_(2.0).sub_(1.0)
        ctx.save_for_backward(y)
        return y

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> torch.Tensor:
        (y,) = ctx.saved_tensors
        return grad * (1.0 - y * y)


class SigmoidTanh(torch.nn.Module):
    """tanh computed as 2 sigmoid(2x) - 1 (equal to 2e-7 in float32), d/dx = 1 - y^2.

    torch.tanh took 390 us on a 1024 x 64 batch on this CPU against 60 us for sigmoid;
    in PPO's small MLPs that was the largest single kernel. The exported actor is the
    same function (numpy tanh in shared.policy).
    """

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return _SigmoidTanhFunction.apply(x)


TANH_MODULES = ({"Tanh"}, {"SigmoidTanh"})  # one kind of tanh throughout an actor


@contextmanager
def distribution_validation(enabled: bool) -> Iterator[None]:
    """torch.distributions argument checks on or off (they cost a quarter of a small PPO
    update here); restored afterwards, since the switch is process-wide."""
    before = torch.distributions.Distribution._validate_args
    torch.distributions.Distribution.set_default_validate_args(enabled)
    try:
        yield
    finally:
        torch.distributions.Distribution.set_default_validate_args(before)


def make_training_env(domain: str, variant: int, settings: PPOSettings, seed: int) -> VecEnv:
    if settings.vec_env == "spaceship":
        env: VecEnv = SpaceshipVecEnv(
            settings.n_envs, variant, shaped=settings.shaped_reward, seed=seed
        )
    else:
        env = LeanDummyVecEnv([lambda: make_env(domain, variant) for _ in range(settings.n_envs)])
        env.seed(seed)
    if settings.normalize:
        clip = settings.normalize_clip
        env = VecNormalize(env, gamma=settings.gamma, clip_obs=clip, clip_reward=clip)
    return env


_PPO_ARGUMENTS = tuple(
    "n_steps batch_size n_epochs gamma gae_lambda clip_range ent_coef vf_coef max_grad_norm".split()
)
"""PPOSettings fields that SB3's PPO takes as they are, under the same name."""


def build_ppo(env: VecEnv, settings: PPOSettings, seed: int) -> PPO:
    base_lr = settings.learning_rate
    learning_rate = (lambda progress: base_lr * progress) if settings.linear_decay else base_lr
    lean = settings.kernels == "lean"
    # SB3's default optimizer is Adam with eps 1e-5; "lean" keeps it and fuses its kernels.
    optimizer_kwargs = {"eps": 1e-5, "fused": True} if lean else None
    model = PPO(
        "MlpPolicy",
        env,
        learning_rate=learning_rate,
        **{name: getattr(settings, name) for name in _PPO_ARGUMENTS},
        seed=seed,
        device="cpu",
        verbose=0,
        policy_kwargs={
            "net_arch": {"pi": list(settings.hidden), "vf": list(settings.hidden)},
            "activation_fn": _activation_module(settings),
            "log_std_init": settings.log_std_init,
            "ortho_init": settings.ortho_init,
            "optimizer_kwargs": optimizer_kwargs,
        },
    )
    # SB3's default logger makes a folder under /tmp for every model, even at verbose=0.
    model.set_logger(Logger(folder=None, output_formats=[]))
    return model


def _activation_module(settings: PPOSettings) -> type[torch.nn.Module]:
    if settings.activation == "relu":
        return torch.nn.ReLU
    return SigmoidTanh if settings.kernels == "lean" else torch.nn.Tanh


def learn(
    model: PPO,
    settings: PPOSettings,
    steps: int,
    *,
    first: bool = True,
    callback: BaseCallback | None = None,
) -> None:
    """`model.learn` under the settings' kernels (`first=False` continues the count)."""
    with distribution_validation(settings.kernels != "lean"):
        model.learn(total_timesteps=steps, reset_num_timesteps=first, callback=callback)


def actor_from_sb3(policy: Any, action_space: Any, normalizer: VecNormalize | None = None) -> Actor:
    """The actor of an SB3 ActorCriticPolicy: mlp_extractor.policy_net, then action_net.

    With the training env's VecNormalize, the actor carries a frozen copy of its observation
    statistics and acts on raw observations (shared.policy).
    """
    linears = [m for m in policy.mlp_extractor.policy_net if isinstance(m, torch.nn.Linear)]
    activations = {
        type(m).__name__
        for m in policy.mlp_extractor.policy_net
        if not isinstance(m, torch.nn.Linear)
    }
    if activations in TANH_MODULES:
        activation = "tanh"
    elif activations == {"ReLU"}:
        activation = "relu"
    else:
        raise ValueError(f"policy: expected Tanh or ReLU activations, got {sorted(activations)}")
    tensors: dict[str, np.ndarray] = {}
    for i, layer in enumerate(linears):
        tensors[f"hidden.{i}.weight"] = _numpy(layer.weight)
        tensors[f"hidden.{i}.bias"] = _numpy(layer.bias)
    tensors["mean.weight"] = _numpy(policy.action_net.weight)
    tensors["mean.bias"] = _numpy(policy.action_net.bias)
    norm: dict[str, float] = {}
    if normalizer is not None and normalizer.norm_obs:
        statistics = cast(RunningMeanStd, normalizer.obs_rms)  # one, for a Box space
        tensors[OBS_MEAN] = np.array(statistics.mean, dtype=np.float64)
        tensors[OBS_VAR] = np.array(statistics.var, dtype=np.float64)
        norm = {"obs_clip": float(normalizer.clip_obs), "obs_epsilon": float(normalizer.epsilon)}
    low, high = box_bounds(action_space)
    config = ActorConfig(
        obs_dim=int(linears[0].in_features),
        act_dim=int(policy.action_net.out_features),
        action_low=low,
        action_high=high,
        hidden=tuple(int(m.out_features) for m in linears),
        activation=activation,
        **norm,
    )
    return Actor(config, tensors)


def warm_start(model: PPO, env: VecEnv, candidate: StartCandidate) -> None:
    """Load the candidate's actor into the PPO policy, and its frozen observation statistics
    into the env's VecNormalize (weighted by the steps they came from, so they move as
    slowly as they would have in the candidate's own training)."""
    actor = candidate.actor()
    policy = model.policy
    linears = [m for m in policy.mlp_extractor.policy_net if isinstance(m, torch.nn.Linear)]
    action_net = policy.action_net
    assert isinstance(action_net, torch.nn.Linear)  # SB3's for a Box action space
    if [layer.out_features for layer in linears] != list(actor.config.hidden):
        raise ValueError(
            f"collector v{candidate.variant}: hidden layers {actor.config.hidden} do not "
            f"match the PPO policy's {[layer.out_features for layer in linears]}"
        )
    with torch.no_grad():
        for i, layer in enumerate(linears):
            layer.weight.copy_(torch.from_numpy(actor.tensors[f"hidden.{i}.weight"]))
            layer.bias.copy_(torch.from_numpy(actor.tensors[f"hidden.{i}.bias"]))
        action_net.weight.copy_(torch.from_numpy(actor.tensors["mean.weight"]))
        action_net.bias.copy_(torch.from_numpy(actor.tensors["mean.bias"]))
    _load_statistics(env, actor, candidate)


def _load_statistics(env: VecEnv, actor: Actor, candidate: StartCandidate) -> None:
    normalizer = _normalizer(env)
    if (normalizer is not None and normalizer.norm_obs) != actor.config.normalises:
        raise ValueError(
            f"collector v{candidate.variant}: observation normalisation differs between "
            "the collector and the oracle's training env"
        )
    if normalizer is None or not normalizer.norm_obs:
        return
    statistics = normalizer.obs_rms
    assert isinstance(statistics, RunningMeanStd)  # one, for a Box space
    statistics.mean = np.array(actor.tensors[OBS_MEAN], dtype=np.float64)
    statistics.var = np.array(actor.tensors[OBS_VAR], dtype=np.float64)
    statistics.count = float(max(candidate.training_steps, 1))
    if actor.config.obs_clip is not None:
        normalizer.clip_obs = actor.config.obs_clip


def _normalizer(env: VecEnv) -> VecNormalize | None:
    return env if isinstance(env, VecNormalize) else None


class SnapshotCallback(BaseCallback):
    """Copies the actor (with the normalisation statistics of that moment) whenever the
    training has consumed the next threshold of steps; it only reads, so the training is
    the same with or without it."""

    def __init__(self, thresholds: list[int], env: VecEnv, action_space: Any) -> None:
        super().__init__()
        self.pending = sorted(thresholds)
        self.env, self.action_space = env, action_space
        self.taken: list[tuple[int, Actor]] = []  # (steps trained on, actor)

    def _on_rollout_start(self) -> None:
        # Called before each rollout, i.e. right after the previous update.
        self._take(lambda threshold: self.num_timesteps >= threshold)

    def _on_training_end(self) -> None:
        # A budget of few rollouts can end before a threshold's rollout start: those
        # snapshots are the final actor.
        self._take(lambda threshold: True)

    def _take(self, due: Any) -> None:
        while self.pending and due(self.pending[0]):
            self.pending.pop(0)
            actor = actor_from_sb3(self.model.policy, self.action_space, _normalizer(self.env))
            self.taken.append((int(self.num_timesteps), actor))

    def _on_step(self) -> bool:
        return True


def snapshot_thresholds(steps: int, snapshots: int) -> list[int]:
    """Steps after which snapshot k = 1..snapshots is taken: k / (snapshots + 1) of them."""
    return [steps * k // (snapshots + 1) for k in range(1, snapshots + 1)]


def _numpy(tensor: torch.Tensor) -> np.ndarray:
    return tensor.detach().cpu().numpy().astype(np.float32)


def train_and_evaluate(job: CollectorJob) -> CollectorResult:
    """Train, extract the actor, evaluate it on its own variant against a random policy
    (`units.train_collector`, the unit the executors run, calls this in the worker)."""
    torch.set_num_threads(1)
    settings = job.settings or ppo_settings(job.domain)
    seed = job.ppo_seed
    returns = {c.variant: own_returns(job, c.actor()) for c in job.starts}
    env = make_training_env(job.domain, job.variant, settings, seed)
    model = build_ppo(env, settings, seed)
    candidate = None
    if returns:
        start_variant = best_start({v: float(r.mean()) for v, r in returns.items()})
        candidate = next(c for c in job.starts if c.variant == start_variant)
        warm_start(model, env, candidate)
    callback = SnapshotCallback(
        snapshot_thresholds(job.ppo_steps, job.snapshots), env, env.action_space
    )
    start = time.perf_counter()
    learn(model, settings, job.ppo_steps, callback=callback)
    wall = time.perf_counter() - start
    actor = actor_from_sb3(model.policy, env.action_space, _normalizer(env))
    env.close()
    evaluation = evaluate_actor(job.domain, job.variant, actor, job.seed, job.eval_episodes)
    weights, config = actor_to_safetensors(actor)
    oracle: dict[str, Any] = {}
    if candidate is not None:
        weights, architecture, evaluation, oracle = keep_better(
            (weights, config.to_json()), candidate, evaluation, returns
        )
    else:
        architecture = config.to_json()
    stats = {
        "role": "collector",
        "preset": job.preset,
        "seed": job.seed,
        "variant": job.variant,
        "training_steps": int(model.num_timesteps),
        "requested_steps": job.ppo_steps,
        "train_wall_s": round(wall, 3),
        "train_steps_per_s": round(model.num_timesteps / wall, 1),
        "ppo": settings.to_json(),
        **evaluation,
        **oracle,
    }
    if job.attempt:
        stats["attempt"] = job.attempt
        stats["ppo_seed"] = seed
    snapshots = [
        _snapshot(job, k, steps, snap, stats)
        for k, (steps, snap) in enumerate(callback.taken, start=1)
    ]
    return CollectorResult(job.domain, job.variant, weights, architecture, stats, snapshots)


def _snapshot(
    job: CollectorJob, index: int, steps: int, actor: Actor, collector_stats: dict[str, Any]
) -> Snapshot:
    weights, config = actor_to_safetensors(actor)
    keep = ("preset", "seed", "variant", "requested_steps", "ppo", "attempt", "ppo_seed")
    stats = {
        **{k: collector_stats[k] for k in keep if k in collector_stats},
        # Never one of the collectors (train or oracle): its role and variant say so.
        "role": "snapshot",
        "snapshot": index,
        "snapshots": job.snapshots,
        "training_steps": steps,
        **evaluate_actor(job.domain, job.variant, actor, job.seed, job.eval_episodes),
    }
    return Snapshot(index, weights, config.to_json(), stats)


def evaluate_actor(
    domain: str, variant: int, actor: Actor, seed: int, episodes: int
) -> dict[str, Any]:
    """Mean and std of the paper's return: the deterministic actor, and random actions."""
    seeds = evaluation_seeds(seed, variant, episodes)
    own = episode_returns(run_episodes(domain, variant, actor, seeds))
    random = episode_returns(run_episodes(domain, variant, None, seeds))
    return {
        "eval_episodes": episodes,
        "return_mean": float(own.mean()),
        "return_std": float(own.std()),
        "random_return_mean": float(random.mean()),
        "random_return_std": float(random.std()),
    }


def evaluation_seeds(seed: int, variant: int, episodes: int) -> list[int]:
    return [derive_seed(seed, EVAL_EPISODE, variant, e) for e in range(episodes)]


def own_returns(job: CollectorJob, actor: Actor) -> np.ndarray:
    """The actor's returns on the job's variant, on the job's evaluation episodes."""
    seeds = evaluation_seeds(job.seed, job.variant, job.eval_episodes)
    return episode_returns(run_episodes(job.domain, job.variant, actor, seeds))
