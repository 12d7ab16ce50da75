"""The checks of a ``Config`` at construction: each names the field, the value and what
is allowed (``field=VALUE is invalid; allowed: ...``), so a bad flag, TOML line or
checkpoint fails in one line before anything runs.

Kept apart from ``config`` so that the dataclass reads as the list of fields it is.
"""

from __future__ import annotations

import dataclasses
import math
from typing import TYPE_CHECKING, Literal, get_args

from ddpg_jax.config_text import MAX_LAYERS, MAX_STRING, MAX_WIDTH, show
from ddpg_jax.env_params import MAX_LATENCY, parse_ranges
from ddpg_jax.replay_settings import FLOAT32_MAX, check_n_step, check_per

if TYPE_CHECKING:
    from ddpg_jax.config import Config

NoiseKind = Literal["ou", "gaussian"]
BufferKind = Literal["uniform", "prioritized"]

# Counters and sizes live in int32 on the device, seeds in uint32 (a larger seed wraps
# around in jax.random.PRNGKey), and floats enter float32 computations.
INT32_MAX = 2**31 - 1
UINT32_MAX = 2**32 - 1
SEED_FIELDS = ("seed", "eval_seed")
MAX_EVAL_EPISODES = 10_000
OPTIONAL_STRINGS = ("randomize",)  # string fields that may be empty (off)


def validate(cfg: Config) -> None:
    """Checks every field of ``cfg`` and the rules between fields; floats given as
    integers become floats and ``hidden_sizes`` a tuple (the dataclass is frozen, so
    through ``object.__setattr__``).

    Raises:
      ValueError: ``field=VALUE is invalid; allowed: ...`` for the first field that fails.
    """
    _check_sizes(cfg)
    _check_types(cfg)
    # -- checkpoints and resuming --
    _non_negative(cfg, "checkpoint_every")
    _positive(cfg, "keep_checkpoints")
    _positive(cfg, "total_steps", "batch_size", "buffer_size", "eval_episodes", "log_every")
    _non_negative(cfg, "warmup_steps", "eval_every", "seed", "eval_seed")
    _positive(cfg, "actor_lr", "critic_lr", "noise_scale")
    _non_negative(cfg, "ou_theta", "noise_decay_steps", "lr_decay_steps")
    for name in ("noise_final_fraction", "lr_final_fraction"):
        if not 0.0 <= getattr(cfg, name) <= 1.0:
            _fail(cfg, name, "a number in [0, 1]")
    _finite(cfg, "ou_mu")
    if not 1 <= cfg.learning_starts:
        _fail(cfg, "learning_starts", "an integer >= 1")
    if not 0.0 <= cfg.gamma <= 1.0:
        _fail(cfg, "gamma", "a number in [0, 1]")
    if not 0.0 < cfg.tau <= 1.0:
        _fail(cfg, "tau", "a number in (0, 1]")
    if cfg.batch_size > cfg.buffer_size:
        raise ValueError(
            f"batch_size={cfg.batch_size!r} is larger than buffer_size={cfg.buffer_size!r}; "
            "allowed: batch_size <= buffer_size"
        )
    if cfg.learning_starts > cfg.buffer_size:
        raise ValueError(
            f"learning_starts={cfg.learning_starts!r} is larger than buffer_size="
            f"{cfg.buffer_size!r}; allowed: learning_starts <= buffer_size"
        )
    if len(cfg.hidden_sizes) == 0 or any(h < 1 for h in cfg.hidden_sizes):
        _fail(cfg, "hidden_sizes", "a non-empty list of positive integers")
    if cfg.ou_theta > 2.0:
        # Euler steps of dx = θ(μ - x) diverge for θ > 2.
        _fail(cfg, "ou_theta", "a number in [0, 2]")
    if cfg.eval_episodes > MAX_EVAL_EPISODES:
        # An evaluation steps one environment per episode in lockstep.
        _fail(cfg, "eval_episodes", f"an integer in [1, {MAX_EVAL_EPISODES}]")
    if ":" in cfg.env_id:
        # "module:Env-v0" makes Gymnasium import a module: a config (or a checkpoint's
        # config) would run code. Register the environment and pass its id instead.
        _fail(cfg, "env_id", "a registered Gymnasium id without a 'module:' prefix")
    _check_replay(cfg)
    _check_switches(cfg)
    _check_demos(cfg)
    _check_robust_training(cfg)


def _fail(cfg: Config, name: str, allowed: str) -> None:
    raise ValueError(f"{name}={show(getattr(cfg, name))} is invalid; allowed: {allowed}")


def _check_types(cfg: Config) -> None:
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        default = f.default
        if f.name == "noise":
            if value not in get_args(NoiseKind):
                _fail(cfg, f.name, " or ".join(repr(k) for k in get_args(NoiseKind)))
        elif f.name == "buffer":
            if value not in get_args(BufferKind):
                _fail(cfg, f.name, " or ".join(repr(k) for k in get_args(BufferKind)))
        elif isinstance(default, bool):
            if not isinstance(value, bool):
                _fail(cfg, f.name, "true or false")
        elif isinstance(default, int):
            if isinstance(value, bool) or not isinstance(value, int):
                _fail(cfg, f.name, "an integer")
            upper = UINT32_MAX if f.name in SEED_FIELDS else INT32_MAX
            if value > upper:
                _fail(cfg, f.name, f"an integer <= {upper}")
        elif isinstance(default, float):
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                _fail(cfg, f.name, "a number")
            try:
                as_float = float(value)
            except OverflowError:  # an integer beyond float range
                as_float = math.inf
            if not math.isfinite(as_float):
                _fail(cfg, f.name, "a finite number")
            if abs(as_float) > FLOAT32_MAX:
                _fail(cfg, f.name, f"a finite float32 number (|x| <= {FLOAT32_MAX:.4g})")
            object.__setattr__(cfg, f.name, as_float)
        elif f.name == "demos":
            if not isinstance(value, str):
                _fail(cfg, f.name, "a file name, or \"\" for none")
        elif isinstance(default, str):
            if not isinstance(value, str) or not (value or f.name in OPTIONAL_STRINGS):
                _fail(cfg, f.name, "a non-empty string")
        elif f.name == "hidden_sizes":
            if not isinstance(value, (tuple, list)) or not all(
                isinstance(h, int) and not isinstance(h, bool) for h in value
            ):
                _fail(cfg, f.name, "a list of positive integers")
            if any(h > INT32_MAX for h in value):
                _fail(cfg, f.name, f"a list of positive integers <= {INT32_MAX}")
            object.__setattr__(cfg, f.name, tuple(value))


def _check_replay(cfg: Config) -> None:
    # The buffers' own checks, with the config's field names in the messages.
    check_n_step(cfg.n_step, cfg.buffer_size, capacity_name="buffer_size")
    check_per(cfg.per_alpha, cfg.per_beta0, cfg.per_beta_steps, cfg.per_eps, prefix="per_",
              capacity=cfg.buffer_size)


def _check_switches(cfg: Config) -> None:
    if not 0.0 <= cfg.critic_dropout < 1.0:
        _fail(cfg, "critic_dropout", "a number in [0, 1)")
    _non_negative(cfg, "weight_decay", "grad_clip_norm", "target_policy_noise", "actor_preact_penalty")
    _positive(cfg, "target_noise_clip", "policy_delay")
    if not 0 <= cfg.pixel_shift <= 16 or (cfg.pixel_shift and not cfg.pixels):
        _fail(cfg, "pixel_shift", "an integer in [0, 16], above 0 only with pixels=true")


def _check_demos(cfg: Config) -> None:
    _non_negative(cfg, "bc_weight", "bc_steps")
    if cfg.bc_weight and not cfg.demos:
        _fail(cfg, "bc_weight", "0 without demos (give --demos FILE to clone its actions)")
    if cfg.demos and cfg.pixels:
        _fail(cfg, "demos", "\"\" with pixels (demo files hold flat observations)")


def _check_robust_training(cfg: Config) -> None:
    parse_ranges(cfg.randomize, cfg.env_id)
    _non_negative(cfg, "train_obs_noise", "train_latency")
    if cfg.pixels and (cfg.randomize or cfg.train_obs_noise or cfg.train_latency):
        _fail(cfg, "randomize" if cfg.randomize else "train_obs_noise" if cfg.train_obs_noise
              else "train_latency", "off with pixels (randomization acts on the state-based envs)")
    if cfg.train_latency > MAX_LATENCY:
        _fail(cfg, "train_latency", f"an integer in [0, {MAX_LATENCY}]")


def _positive(cfg: Config, *names: str) -> None:
    for name in names:
        if not getattr(cfg, name) > 0:
            kind = "an integer" if isinstance(getattr(cfg, name), int) else "a number"
            _fail(cfg, name, f"{kind} > 0")


def _non_negative(cfg: Config, *names: str) -> None:
    for name in names:
        if not getattr(cfg, name) >= 0:
            kind = "an integer" if isinstance(getattr(cfg, name), int) else "a number"
            _fail(cfg, name, f"{kind} >= 0")


def _finite(cfg: Config, *names: str) -> None:
    for name in names:
        if not math.isfinite(getattr(cfg, name)):
            _fail(cfg, name, "a finite number")


def _check_sizes(cfg: Config) -> None:
    """Strings of at most MAX_STRING characters; at most MAX_LAYERS hidden layers of at
    most MAX_WIDTH units. Checked first, so that no message repeats a huge value."""
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        if isinstance(value, str) and len(value) > MAX_STRING:
            raise ValueError(f"{f.name}=<a string of {len(value)} characters> is invalid; "
                             f"allowed: at most {MAX_STRING} characters")
    layers = cfg.hidden_sizes
    if isinstance(layers, (list, tuple)) and len(layers) > MAX_LAYERS:
        raise ValueError(f"hidden_sizes=<a list of {len(layers)} layers> is invalid; allowed: "
                         f"at most {MAX_LAYERS} layers of at most {MAX_WIDTH} units")
    if isinstance(layers, (list, tuple)) and any(isinstance(h, int) and h > MAX_WIDTH for h in layers):
        _fail(cfg, "hidden_sizes", f"at most {MAX_LAYERS} layers of at most {MAX_WIDTH} units")
