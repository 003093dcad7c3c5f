"""One collector's training: stable-baselines3 PPO on many envs of one variant in one process.

Returns the actor as safetensors plus its architecture JSON (shared.policy.ActorConfig)
and stats: steps, wall time, steps/s, and the mean return of the deterministic actor on
its own variant next to a random policy's (the paper's reward, over a few episodes).
"""

from __future__ import annotations

import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.vec_env import DummyVecEnv, VecEnv

from client.collect.presets import PPOSettings, ppo_settings
from client.collect.rollout import episode_returns, run_episodes
from client.collect.seeds import COLLECTOR, EVAL_EPISODE, derive_seed
from client.collect.vec_spaceship import SpaceshipVecEnv
from shared.domains import make_env
from shared.policy import Actor, ActorConfig, actor_to_safetensors, box_bounds


@dataclass(frozen=True)
class CollectorJob:
    domain: str
    variant: int
    seed: int
    ppo_steps: int
    eval_episodes: int
    preset: str
    settings: PPOSettings | None = None

    @property
    def key(self) -> int:
        return self.variant

    def label(self) -> str:
        return f"collector v{self.variant}"


@dataclass
class CollectorResult:
    domain: str
    variant: int
    weights: bytes
    architecture: dict[str, Any]
    stats: dict[str, Any]

    @property
    def steps(self) -> int:
        return int(self.stats["training_steps"])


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
            self.buf_obs[None][index] = obs
        return self.buf_obs[None].copy(), self.buf_rews.copy(), self.buf_dones.copy(), infos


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
        return SpaceshipVecEnv(settings.n_envs, variant, shaped=settings.shaped_reward, seed=seed)
    env = LeanDummyVecEnv([lambda: make_env(domain, variant) for _ in range(settings.n_envs)])
    env.seed(seed)
    return env


def build_ppo(env: VecEnv, settings: PPOSettings, seed: int) -> PPO:
    base_lr = settings.learning_rate
    learning_rate = (lambda progress: base_lr * progress) if settings.linear_decay else base_lr
    lean = settings.kernels == "lean"
    # SB3's default optimizer is Adam with eps 1e-5; "lean" keeps it and fuses its kernels.
    optimizer_kwargs = {"eps": 1e-5, "fused": True} if lean else None
    model = PPO(
        "MlpPolicy", env, learning_rate=learning_rate, n_steps=settings.n_steps,
        batch_size=settings.batch_size, n_epochs=settings.n_epochs, gamma=settings.gamma,
        gae_lambda=settings.gae_lambda, clip_range=settings.clip_range,
        ent_coef=settings.ent_coef, vf_coef=settings.vf_coef,
        max_grad_norm=settings.max_grad_norm, seed=seed, device="cpu", verbose=0,
        policy_kwargs={
            "net_arch": {"pi": list(settings.hidden), "vf": list(settings.hidden)},
            "activation_fn": SigmoidTanh if lean else torch.nn.Tanh,
            "log_std_init": settings.log_std_init,
            "optimizer_kwargs": optimizer_kwargs,
        },
    )
    # SB3's default logger makes a folder under /tmp for every model, even at verbose=0.
    model.set_logger(Logger(folder=None, output_formats=[]))
    return model


def learn(model: PPO, settings: PPOSettings, steps: int, *, first: bool = True) -> None:
    """`model.learn` under the settings' kernels (`first=False` continues the count)."""
    with distribution_validation(settings.kernels != "lean"):
        model.learn(total_timesteps=steps, reset_num_timesteps=first)


def actor_from_sb3(policy: Any, action_space: Any) -> Actor:
    """The actor of an SB3 ActorCriticPolicy: mlp_extractor.policy_net, then action_net."""
    linears = [m for m in policy.mlp_extractor.policy_net if isinstance(m, torch.nn.Linear)]
    activations = {type(m).__name__ for m in policy.mlp_extractor.policy_net
                   if not isinstance(m, torch.nn.Linear)}
    if activations not in TANH_MODULES:
        raise ValueError(f"policy: expected Tanh activations, got {sorted(activations)}")
    tensors: dict[str, np.ndarray] = {}
    for i, layer in enumerate(linears):
        tensors[f"hidden.{i}.weight"] = _numpy(layer.weight)
        tensors[f"hidden.{i}.bias"] = _numpy(layer.bias)
    tensors["mean.weight"] = _numpy(policy.action_net.weight)
    tensors["mean.bias"] = _numpy(policy.action_net.bias)
    low, high = box_bounds(action_space)
    config = ActorConfig(
        obs_dim=int(linears[0].in_features), act_dim=int(policy.action_net.out_features),
        action_low=low, action_high=high, hidden=tuple(int(m.out_features) for m in linears),
    )
    return Actor(config, tensors)


def _numpy(tensor: torch.Tensor) -> np.ndarray:
    return tensor.detach().cpu().numpy().astype(np.float32)


def train_collector(job: CollectorJob) -> CollectorResult:
    """Train, extract the actor, evaluate it on its own variant against a random policy."""
    torch.set_num_threads(1)
    settings = job.settings or ppo_settings(job.domain)
    seed = derive_seed(job.seed, COLLECTOR, job.variant)
    env = make_training_env(job.domain, job.variant, settings, seed)
    model = build_ppo(env, settings, seed)
    start = time.perf_counter()
    learn(model, settings, job.ppo_steps)
    wall = time.perf_counter() - start
    actor = actor_from_sb3(model.policy, env.action_space)
    env.close()
    evaluation = evaluate_actor(job.domain, job.variant, actor, job.seed, job.eval_episodes)
    weights, config = actor_to_safetensors(actor)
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
    }
    return CollectorResult(job.domain, job.variant, weights, config.to_json(), stats)


def evaluate_actor(
    domain: str, variant: int, actor: Actor, seed: int, episodes: int
) -> dict[str, Any]:
    """Mean and std of the paper's return: the deterministic actor, and random actions."""
    seeds = [derive_seed(seed, EVAL_EPISODE, variant, e) for e in range(episodes)]
    own = episode_returns(run_episodes(domain, variant, actor, seeds))
    random = episode_returns(run_episodes(domain, variant, None, seeds))
    return {
        "eval_episodes": episodes,
        "return_mean": float(own.mean()),
        "return_std": float(own.std()),
        "random_return_mean": float(random.mean()),
        "random_return_std": float(random.std()),
    }
