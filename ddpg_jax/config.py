"""The one configuration of a DDPG run.

A frozen dataclass drives the CLI (each field's docstring is its ``--help`` text),
TOML config files, checkpoints and the logged hyperparameters. Nothing reads a
hyperparameter from anywhere else.

The defaults of the algorithm's hyperparameters are the original tutorial's table
(γ 0.99, τ 0.005, actor lr 1e-4, critic lr 1e-3, batch 128, buffer 100 000, hidden
256, OU θ 0.15 σ 0.2 μ 0).
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import tomllib
from pathlib import Path
from typing import Any

from ddpg_jax.config_checks import (  # noqa: F401 (importable from here, as before)
    INT32_MAX,
    MAX_EVAL_EPISODES,
    SEED_FIELDS,
    UINT32_MAX,
    BufferKind,
    NoiseKind,
    validate,
)
from ddpg_jax.config_text import (  # noqa: F401 (the caps are importable from here too)
    MAX_FILE_BYTES,
    MAX_LAYERS,
    MAX_STRING,
    MAX_WIDTH,
    read_capped,
    read_file,
    show,
    toml_value,
)
from ddpg_jax.pixel_format import pixels_id


@dataclasses.dataclass(frozen=True)
class Config:
    """Hyperparameters and run settings of one DDPG run."""

    env_id: str = "Pendulum-v1"
    """Gymnasium environment id (a continuous Box action space is required)."""
    pixels: bool = False
    """Observe the environment through its rendered frames: 3 stacked grayscale 84x84 frames, a CNN encoder shared by actor and critic (the device loop draws Pendulum-v1's in JAX)."""
    pixel_shift: int = 0
    """DrQ's random shift of the pixel observations in each update: pad this many pixels (edges replicated) and crop back at a random offset per sample; 0 is off (DrQ's is 4; needs pixels)."""
    seed: int = 0
    """Integer seed from which every key and the environment's RNG are derived."""
    total_steps: int = 20_000
    """Number of environment steps to train for."""
    warmup_steps: int = 0
    """Initial environment steps that take uniformly random actions instead of the policy."""
    learning_starts: int = 128
    """Updates start once the buffer holds this many transitions (the tutorial: one batch)."""
    gamma: float = 0.99
    """Discount factor γ."""
    tau: float = 0.005
    """Polyak coefficient τ of the soft target updates, in (0, 1]."""
    actor_lr: float = 1e-4
    """Adam learning rate of the actor."""
    critic_lr: float = 1e-3
    """Adam learning rate of the critic."""
    batch_size: int = 128
    """Transitions per update."""
    buffer_size: int = 100_000
    """Capacity of the replay buffer."""
    hidden_sizes: tuple[int, ...] = (256, 256)
    """Widths of the hidden layers of both the actor and the critic."""
    noise: NoiseKind = "ou"
    """Exploration noise added to the actor's [-1, 1] output: Ornstein-Uhlenbeck or Gaussian."""
    noise_scale: float = 0.2
    """σ of the exploration noise (OU σ, or the Gaussian's standard deviation)."""
    ou_theta: float = 0.15
    """Mean-reversion rate θ of the Ornstein-Uhlenbeck noise."""
    ou_mu: float = 0.0
    """Long-run mean μ of the Ornstein-Uhlenbeck noise."""
    noise_decay_steps: int = 0
    """Scale the exploration noise down linearly over this many env steps, to noise_final_fraction of its size (0: constant noise, the tutorial's)."""
    noise_final_fraction: float = 0.1
    """The fraction of the exploration noise left after noise_decay_steps, in [0, 1]."""
    lr_decay_steps: int = 0
    """Scale both learning rates down linearly over this many updates, to lr_final_fraction of their values (0: constant, the tutorial's)."""
    lr_final_fraction: float = 0.1
    """The fraction of the learning rates left after lr_decay_steps updates, in [0, 1]."""
    bootstrap_on_truncation: bool = True
    """Bootstrap through time-limit truncations; False stores done = terminated or truncated, as the tutorial."""
    eval_every: int = 1_000
    """Run a deterministic evaluation every this many environment steps (0: only at the end)."""
    eval_episodes: int = 10
    """Episodes per evaluation."""
    eval_seed: int = 10_000
    """Evaluation episode i starts from reset(seed=eval_seed + i)."""
    log_every: int = 1_000
    """Write the latest losses to metrics.jsonl every this many environment steps."""

    # -- checkpoints and resuming --
    checkpoint_every: int = 1_000
    """Write a checkpoint every this many environment steps (0: only at the end and on interrupt); a hard kill loses at most this many steps."""
    keep_checkpoints: int = 3
    """Keep this many of the newest checkpoints in RUN_DIR/checkpoints."""

    # Replay: prioritized sampling and n-step returns (ddpg_jax/replay/).
    buffer: BufferKind = "uniform"
    """Replay sampling: uniform, or prioritized (proportional PER, Schaul et al. 2016)."""
    n_step: int = 1
    """n of the n-step returns, cut at episode ends (1: one-step TD targets)."""
    per_alpha: float = 0.6
    """PER α: items are drawn with probability p^α / Σ p^α (0: uniform)."""
    per_beta0: float = 0.4
    """PER β at the first update; importance weights are (N·P(i))^-β / max_batch w."""
    per_beta_steps: int = 20_000
    """PER β rises linearly from per_beta0 to 1 over this many updates."""
    per_eps: float = 1e-6
    """PER ε: an item's priority is |TD error| + ε, so none falls to 0."""

    # Stabilising switches (all off by default: the plain DDPG update, bit for bit).
    critic_dropout: float = 0.0
    """Dropout rate in the critic's hidden layers during updates (DroQ's order: dense, dropout, layer norm, ReLU); never in targets or evaluation (0: off)."""
    critic_layer_norm: bool = False
    """Layer normalisation after each of the critic's hidden dense layers, before the ReLU."""
    weight_decay: float = 0.0
    """Decoupled weight decay of both networks (AdamW, Loshchilov & Hutter 2019; 0: plain Adam)."""
    grad_clip_norm: float = 0.0
    """Clip each network's gradient to this global norm before Adam (0: off)."""
    batch_norm: bool = False
    """Batch normalisation as Lillicrap et al.: the actor's input and hidden layers, the critic's observation input; batch statistics in updates, running ones (in the checkpoint) when acting."""
    twin_critics: bool = False
    """TD3's clipped double Q (Fujimoto et al. 2018): two critics, targets from the smaller target Q; the actor follows critic 1."""
    target_policy_noise: float = 0.0
    """TD3's target policy smoothing: σ of the Gaussian added to μ'(s') in the [-1, 1] action space (0: off)."""
    target_noise_clip: float = 0.5
    """The smoothing noise is clipped to [-c, c] before it is added (and the action to [-1, 1] after)."""
    policy_delay: int = 1
    """TD3's delayed policy updates: the actor and both targets update on every d-th critic update (1: every update)."""
    actor_preact_penalty: float = 0.0
    """Weight w of a penalty w * mean(z^2) on the actor's pre-tanh output z, added to its loss, to keep the tanh out of saturation (0: off)."""

    # Demonstrations (DDPGfD, Vecerik et al. 2017): host loop only.
    demos: str = ""
    """A demo file (ddpg-jax evaluate RUN --save-transitions FILE) put in a part of the replay buffer that is never overwritten, before training ("": none)."""
    bc_weight: float = 0.0
    """Behaviour cloning: the actor's loss adds bc_weight times the mean over the batch's demo samples of ||mu(s) - a_demo||^2 (0: off; needs demos)."""
    bc_steps: int = 0
    """Decay bc_weight linearly to 0 over this many updates (0: constant)."""

    # Training for robustness (on-device loop only; ddpg_jax/envs/perturbed.py).
    randomize: str = ""
    """Domain randomization: each episode draws these physical parameters uniformly, NAME=LOW:HIGH[,...], e.g. mass=0.7:1.3,length=0.8:1.2 (Pendulum-v1: mass, length, gravity, max_torque; '': off)."""
    train_obs_noise: float = 0.0
    """σ of Gaussian noise on every observation during training (evaluations stay nominal; 0: off)."""
    train_latency: int = 0
    """During training the action is applied this many steps late (evaluations stay nominal; 0: off)."""

    def __post_init__(self) -> None:
        validate(self)

    @property
    def gym_id(self) -> str:
        """The Gymnasium id the run makes: ``env_id``, or its pixel variant (``envs.pixels``)."""
        if not self.pixels:
            return self.env_id
        return pixels_id(self.env_id)

    @property
    def num_critics(self) -> int:
        """The size of the critic ensemble: 2 with ``twin_critics`` (TD3), else 1."""
        return 2 if self.twin_critics else 1

    def replace(self, **changes: Any) -> Config:
        """Returns a copy with ``changes`` applied (and validated)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """A JSON/TOML-friendly dict of every field."""
        d = dataclasses.asdict(self)
        d["hidden_sizes"] = list(self.hidden_sizes)
        return d

    @classmethod
    def from_dict(cls, values: dict[str, Any], *, source: str = "config") -> Config:
        """Builds a validated config from a mapping; unknown keys are an error.

        Raises:
          ValueError: naming ``source`` and the field (unknown, wrong type or out of range).
        """
        if not isinstance(values, dict):
            raise ValueError(f"{source}: expected a table of field = value, got {type(values).__name__}")
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted((k for k in values if k not in names), key=str)
        if unknown:
            close = difflib.get_close_matches(str(unknown[0]), names, n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ValueError(
                f"{source}: unknown field {show(unknown[0])}{hint}; allowed fields: {', '.join(sorted(names))}"
            )
        values = dict(values)
        if isinstance(values.get("hidden_sizes"), list):
            values["hidden_sizes"] = tuple(values["hidden_sizes"])
        try:
            return cls(**values)
        except ValueError as e:
            raise ValueError(f"{source}: {e}") from None

    @classmethod
    def from_toml(cls, path: str | Path) -> Config:
        """Loads a config from a TOML file of ``field = value`` lines (a [ddpg] table also works)."""
        data = read_file(Path(path), "TOML", lambda raw: tomllib.loads(raw.decode("utf-8")))
        if set(data) == {"ddpg"} and isinstance(data["ddpg"], dict):
            data = data["ddpg"]
        return cls.from_dict(data, source=f"config file {str(path)!r}")

    @classmethod
    def from_file(cls, path: str | Path) -> Config:
        """Loads a config from a TOML file, or from a ``.json`` file such as a run's own
        ``config.json`` (so a run can be repeated from its directory)."""
        if Path(path).suffix.lower() != ".json":
            return cls.from_toml(path)
        data = read_file(Path(path), "JSON", lambda raw: json.loads(raw.decode("utf-8")))
        return cls.from_dict(data, source=f"config file {str(path)!r}")

    def to_toml(self) -> str:
        """The config as TOML ``field = value`` lines, in field order; ``from_toml`` reads
        it back to an equal config.

        Written here rather than with a TOML library: the config is flat (strings,
        booleans, integers, floats and one list of integers), which takes a few lines.
        """
        return "".join(f"{name} = {toml_value(value)}\n" for name, value in self.to_dict().items())
