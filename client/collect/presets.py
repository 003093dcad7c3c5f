"""The one table of collection presets, and the PPO settings of each domain's collectors.

Every preset keeps the paper's structure (a collector for every variant, train and test;
every train collector rolled out in every train variant); presets only shrink the PPO
steps per collector and the episodes per pair, and `bench-snapshots` adds PPO snapshots of
each train collector as extra policies. Measured costs on this machine (2 cores)
are in docs/collection.md.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace
from typing import Any, Literal

from shared.domains import DOMAINS


@dataclass(frozen=True)
class PPOSettings:
    """stable-baselines3 PPO hyper-parameters for one domain's collectors.

    Batched for speed: many envs in one process (`n_envs`), a large rollout
    (`n_steps * n_envs` samples per update), big minibatches and few epochs, so that the
    gradient step costs little next to the env steps.
    """

    n_envs: int
    n_steps: int
    batch_size: int
    n_epochs: int
    learning_rate: float = 3e-4
    linear_decay: bool = True
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    max_grad_norm: float = 0.5
    log_std_init: float = 0.0
    hidden: tuple[int, ...] = (64, 64)
    # "gym": the domain's gymnasium env, n_envs of them stepped in one process;
    # "spaceship": the natively batched numpy VecEnv of client/collect/vec_spaceship.py.
    vec_env: Literal["gym", "spaceship"] = "gym"
    # spaceship only: train on the end reward -3 * distance (stored episodes keep the paper's).
    shaped_reward: bool = False
    # "lean": the same PPO with cheaper kernels (client/collect/training.py): tanh as
    # 2 sigmoid(2x) - 1 (torch.tanh ran 5x slower than sigmoid here), fused Adam, no
    # argument validation in torch.distributions. "torch": SB3 as shipped.
    kernels: Literal["torch", "lean"] = "torch"
    # SB3's VecNormalize around the training env: running mean/std of the observations and
    # scaling of the rewards by the running std of the discounted return, both clipped to
    # +-normalize_clip. The stored actor carries the frozen observation statistics and acts
    # on raw observations (shared.policy); evaluation and rollouts never see normalised ones.
    normalize: bool = False
    normalize_clip: float = 10.0
    activation: Literal["tanh", "relu"] = "tanh"
    ortho_init: bool = True

    def to_json(self) -> dict[str, Any]:
        data = asdict(self)
        data["hidden"] = list(self.hidden)
        # Fields at the value they had before they existed are left out, so a collector
        # stored before them keeps the JSON it was stored with (the resume check compares it).
        for name, before in _ADDED_FIELDS.items():
            if data[name] == before:
                del data[name]
        return data


# Fields added after collectors were first stored, with the behaviour they had before.
_ADDED_FIELDS: dict[str, Any] = {
    "kernels": "torch",
    "normalize": False,
    "normalize_clip": 10.0,
    "activation": "tanh",
    "ortho_init": True,
}


# MuJoCo domains: 32 envs x 128 steps per update, minibatches of 1024, 4 epochs: as many
# gradient steps per env step as SB3-like 16 x 256, with the policy's forward pass spread
# over twice the envs (swimmer 55% of the raw step rate against 43%, halfcheetah 42%
# against 33%, same run). Wider updates (8192 steps, minibatches of 2048) ran faster but
# learned less per env step; 64 envs made each MuJoCo step slower (cache).
_MUJOCO = PPOSettings(n_envs=32, n_steps=128, batch_size=1024, n_epochs=4, normalize=True)
PPO_SETTINGS: dict[str, PPOSettings] = {
    # The env itself ends the 50-step limit as terminated (it pays the end reward); the
    # shaped end reward is what made PPO learn here at all. The shaped reward is negative,
    # so with gamma 0.99 a later end costs less: variants 3 and 4 learned to hover at the
    # floor for 50 steps (return 6e-7). With gamma 0.999 (episodes last <= 50 steps) they
    # learned 0.88. 256 ships of the batched numpy env per process; the env costs nothing
    # next to the gradient steps, so 2 epochs (1.5-2x faster than 3 epochs of 128 x 64).
    # The rest is PPO's own compute, so: lean kernels, 32-32 MLPs (the observation is 2-d)
    # and minibatches of 4096 at lr 4e-3 (4 gradient steps per update): 64% of the raw env
    # rate against 32% with SB3's kernels, 64-64 and minibatches of 1024 at lr 2e-3, and as
    # good on the hardest variants at 2M steps (6, 8, 9, 10: 0.80 against 0.80).
    "spaceship-charge": PPOSettings(
        n_envs=256,
        n_steps=32,
        batch_size=4096,
        n_epochs=2,
        learning_rate=4e-3,
        gamma=0.999,
        vec_env="spaceship",
        shaped_reward=True,
        kernels="lean",
        hidden=(32, 32),
    ),
    # MuJoCo: VecNormalize (observations and rewards, clip 10), as RL-Zoo's ppo.yml does for
    # all three robots (docs/collection.md: what it sets, and how these adapt it to 32 envs).
    # Swimmer: RL-Zoo's tuned Swimmer-v4 (gamma 0.9999, gae 0.98, lr 6e-4, 4 x 1024 = 4096
    # samples per update, the same as our 32 x 128).
    "swimmer-fluid": replace(_MUJOCO, learning_rate=6e-4, gamma=0.9999, gae_lambda=0.98),
    "halfcheetah-mass": _MUJOCO,
    # Ant: RL-Zoo's Ant-v4 is SB3's defaults with normalisation: 2048 samples per update
    # (here 32 x 64), 10 epochs (minibatches of 256 here, 64 there). Log std -1 at start
    # (std 0.37, as RL-Zoo's AntBulletEnv): under std-1 noise the control cost (0.5 x |a|^2)
    # outweighs the healthy reward and the ant bounces past z = 1.0, which ends the
    # episode: measured here, uniform random actions end episodes after 91-256 steps with
    # -330..218, zero actions survive the 256 steps (215-298).
    "ant-wind": replace(_MUJOCO, n_steps=64, batch_size=256, n_epochs=10, log_std_init=-1.0),
}


@dataclass(frozen=True)
class Preset:
    name: str
    description: str
    # PPO env steps per collector, per domain.
    ppo_steps: dict[str, int]
    episodes_per_pair: int
    # Episodes of the deterministic actor (and of a random policy) for each collector's stats.
    eval_episodes: int = 5
    # PPO snapshots kept along each train collector's training (at k / (snapshots + 1) of its
    # steps), uploaded and rolled out in every train variant like the collectors.
    snapshots: int = 0
    # Mixtures of two train collectors (client/collect/mixtures.py: the weighted mean of
    # their actions), uploaded and rolled out in every train variant like the collectors.
    mixtures: int = 0
    # The quality gate (client/collect/gate.py): a collector under this fraction of the
    # others' median improvement over random is retrained once. 0 turns the gate off.
    gate_fraction: float = 0.5
    # How the test-variant collectors (the oracles) train: "scratch", or "best-train":
    # fine-tuned from the train collector that returns most there (client/collect/oracle.py).
    oracle_start: Literal["scratch", "best-train"] = "scratch"

    def steps_for(self, domain: str) -> int:
        return self.ppo_steps[domain]

    def to_json(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "ppo_steps": dict(self.ppo_steps),
            "episodes_per_pair": self.episodes_per_pair,
            "eval_episodes": self.eval_episodes,
            "snapshots": self.snapshots,
            "mixtures": self.mixtures,
            "gate_fraction": self.gate_fraction,
            "oracle_start": self.oracle_start,
        }


def _all_domains(steps: int) -> dict[str, int]:
    return dict.fromkeys(DOMAINS, steps)


# spaceship: with 1M steps 3 of 20 collectors stayed at 0.55-0.61 (2M: 0.79-0.85).
BENCH_STEPS = {
    "spaceship-charge": 2_000_000,
    "swimmer-fluid": 1_000_000,
    "halfcheetah-mass": 1_500_000,
    "ant-wind": 600_000,
}

PRESETS: dict[str, Preset] = {
    p.name: p
    for p in (
        # One PPO update per collector (SB3 trains whole rollouts: 8192 spaceship steps).
        # No quality gate on the two small presets: their collectors are barely trained
        # (the gate would only retrain noise), and the demo's time budget has no room for it.
        Preset(
            "smoke",
            "seconds: for tests; collectors barely trained",
            ppo_steps={**_all_domains(4096), "spaceship-charge": 8192},
            episodes_per_pair=2,
            eval_episodes=2,
            gate_fraction=0.0,
        ),
        # The demo's, which must finish within 10 minutes on 2 cores with two domains:
        # a swimmer-fluid env step costs about 0.34 ms here (RK4), so its 1000-step
        # episodes are what the budget is spent on.
        Preset(
            "quick",
            "a few minutes on 2 cores (swimmer-fluid): for the demo",
            ppo_steps={
                "spaceship-charge": 200_000,
                "swimmer-fluid": 16_384,
                "halfcheetah-mass": 16_384,
                "ant-wind": 16_384,
            },
            episodes_per_pair=2,
            eval_episodes=2,
            gate_fraction=0.0,
        ),
        Preset(
            "bench",
            "what benchmarks use: one domain within about an hour on 2 cores",
            ppo_steps=BENCH_STEPS,
            episodes_per_pair=20,
            eval_episodes=5,
            oracle_start="best-train",
        ),
        # bench's collectors (the same PPO runs: snapshots only read the weights) plus 3 PPO
        # snapshots of each train collector at 1/4, 1/2 and 3/4 of its steps: 4 policies per
        # train variant, rolled out in every train variant with 5 episodes per pair instead
        # of 20, so a dataset holds as many episodes as bench's (15 x 60 x 5 = 4,500).
        Preset(
            "bench-snapshots",
            "bench plus 3 PPO snapshots per train collector, same episodes",
            ppo_steps=BENCH_STEPS,
            episodes_per_pair=5,
            eval_episodes=5,
            snapshots=3,
            oracle_start="best-train",
        ),
        # bench's collectors plus 45 mixtures of two train collectors each (pairs and
        # weights 0.25 / 0.5 / 0.75 drawn from the seed): policies between the collectors'
        # islands, 15 + 45 = 60 policies x 15 variants x 5 episodes = 4,500, as bench's.
        Preset(
            "bench-mixtures",
            "bench plus 45 two-collector mixtures, same episodes",
            ppo_steps=BENCH_STEPS,
            episodes_per_pair=5,
            eval_episodes=5,
            mixtures=45,
            oracle_start="best-train",
        ),
        Preset(
            "paper",
            "the paper's scale (3e6 steps as in the reference), for a Ray cluster",
            ppo_steps=_all_domains(3_000_000),
            episodes_per_pair=50,
            eval_episodes=10,
            oracle_start="best-train",
        ),
    )
}


def get_preset(name: str) -> Preset:
    try:
        return PRESETS[name]
    except KeyError:
        raise ValueError(f"preset: unknown {name!r} (known: {', '.join(PRESETS)})") from None


def ppo_settings(domain: str) -> PPOSettings:
    try:
        return PPO_SETTINGS[domain]
    except KeyError:
        raise ValueError(f"domain: no PPO settings for {domain!r}") from None
