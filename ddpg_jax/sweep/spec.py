"""A sweep written down in one TOML file, checked before anything runs.

```toml
[sweep]
name = "lr_grid"            # the study's name (default: the file's stem)
sampler = "grid"            # grid | random | tpe
trials = 4                  # random/tpe: how many; grid: every point (leave it out)
seeds = "0-1"               # per trial: "0-7", "0,3,5", or a list of integers
total_steps = 2000          # env steps per run (the budget of one run)
metric = "final_return"     # final_return | auc (mean evaluation return over training)
direction = "maximize"      # maximize | minimize
batch_trials = 8            # trials asked for at once and trained as one batch
sampler_seed = 0            # random/tpe: the sampler's seed
host_baseline_runs = 0      # after the trials: this many host-loop runs, for the speed-up
loop = "auto"               # auto (on the device where the env has a JAX version) | device | host

[base]                      # any config field (ddpg-jax train --help)
eval_every = 500

[space]                     # grid: lists; random/tpe: lists (categorical) or tables
actor_lr = [1e-4, 3e-4]
critic_lr = { log_uniform = [1e-4, 1e-3] }
gamma = { uniform = [0.95, 0.99] }
batch_size = { choice = [64, 128, 256] }
```

Every error names the file, the key and what is allowed (``SweepFileError``, a
``ValueError``), in one line that shows a long value only in part. What a file may hold is
capped (its size, a list's length, the number of trials and seeds): past a cap a sweep
would only fail later, after a long enqueueing or compile.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import reprlib
import tomllib
from pathlib import Path
from typing import Any

from ddpg_jax.config import UINT32_MAX, Config, read_capped
from ddpg_jax.errors import SweepFileError  # noqa: F401 (importable from here too)
from ddpg_jax.seed_ranges import parse_seeds

SAMPLERS = ("grid", "random", "tpe")
METRICS = ("final_return", "auc")
DIRECTIONS = ("maximize", "minimize")
DISTRIBUTIONS = ("uniform", "log_uniform", "choice")
# Set by the [sweep] table, never by [base] or [space].
RESERVED = ("seed", "total_steps")

# [sweep] key -> (type, default); None: required.
SWEEP_KEYS: dict[str, tuple[type | tuple[type, ...], Any]] = {
    "name": (str, None), "sampler": (str, "grid"), "trials": (int, None),
    "seeds": ((str, list, int), "0"), "total_steps": (int, None),
    "metric": (str, "final_return"), "direction": (str, "maximize"),
    "batch_trials": (int, 8), "sampler_seed": (int, 0), "host_baseline_runs": (int, 0),
    "loop": (str, "auto"),
}
LOOPS = ("auto", "device", "host")
MAX_TRIALS = 10_000  # each is enqueued in the study before the first one trains
MAX_VALUES = 1_000  # values of one searched field, each checked as a config
MAX_SEEDS = 1_000
MAX_NAME = 128
MAX_BASELINE_RUNS = 1_000  # one process each
# [sweep] key -> the largest value allowed.
INT_CAPS = {"trials": MAX_TRIALS, "batch_trials": MAX_TRIALS, "sampler_seed": UINT32_MAX,
            "host_baseline_runs": MAX_BASELINE_RUNS}


@dataclasses.dataclass(frozen=True)
class Param:
    """One searched field: ``kind`` is ``grid`` (``values``), ``choice`` (``values``),
    ``uniform`` or ``log_uniform`` (``low``, ``high``)."""

    name: str
    kind: str
    values: tuple[Any, ...] = ()
    low: float = 0.0
    high: float = 0.0


@dataclasses.dataclass(frozen=True)
class SweepSpec:
    path: str
    name: str
    sampler: str
    trials: int
    seeds: tuple[int, ...]
    total_steps: int
    metric: str
    direction: str
    batch_trials: int
    sampler_seed: int
    host_baseline_runs: int
    loop: str
    base: dict[str, Any]
    space: tuple[Param, ...]

    def config(self, params: dict[str, Any], seed: int) -> Config:
        """The config of one run: the base, the trial's ``params``, the seed and budget."""
        return Config.from_dict({**self.base, **params, "seed": seed, "total_steps": self.total_steps},
                                source=f"sweep file {self.path!r}")

    def grid(self) -> list[dict[str, Any]]:
        """Every point of a grid sweep, the last parameter varying fastest."""
        names = [p.name for p in self.space]
        return [dict(zip(names, combo, strict=True))
                for combo in itertools.product(*(p.values for p in self.space))]


def load_spec(path: str | Path) -> SweepSpec:
    """Reads and checks a sweep file; nothing runs before this has passed.

    Raises:
      SweepFileError: naming the file, the key and the reason.
    """
    path = Path(path)
    where = str(path)
    try:
        text = read_capped(path, "sweep file").decode("utf-8")
    except FileNotFoundError:
        raise SweepFileError(f"sweep file {where!r} does not exist") from None
    except (OSError, UnicodeDecodeError) as e:
        raise SweepFileError(f"sweep file {where!r} cannot be read: {e}") from None
    except ValueError as e:  # larger than the cap
        raise SweepFileError(str(e)) from None
    try:
        data = tomllib.loads(text)
    except RecursionError:
        raise SweepFileError(f"sweep file {where!r} nests its values too deeply; allowed: the "
                             "tables [sweep], [base] and [space] of key = value") from None
    except ValueError as e:  # TOMLDecodeError, or an integer over Python's digit limit
        raise SweepFileError(f"sweep file {where!r} is not valid TOML: {_cut(str(e), 200)}") from None

    def fail(key: str, reason: str):
        raise SweepFileError(f"sweep file {where!r}: {_cut(key)}: {reason}")

    unknown = sorted(set(data) - {"sweep", "base", "space"})
    if unknown:
        fail(unknown[0], "unknown table; allowed: [sweep], [base], [space]")
    for table in ("sweep", "base", "space"):
        if not isinstance(data.get(table, {}), dict):
            fail(table, "must be a table")
    sweep = _sweep_table(data.get("sweep", {}), path.stem, fail)
    base = dict(data.get("base", {}))
    for key in base:
        if key in RESERVED:
            fail(f"[base].{key}", f"is set in [sweep] ({'seeds' if key == 'seed' else key})")
    try:
        Config.from_dict({**base, "total_steps": sweep["total_steps"]}, source="config")
    except ValueError as e:
        fail("[base]", str(e).removeprefix("config: "))
    space = _space(data.get("space", {}), sweep["sampler"], base, sweep["total_steps"], fail)
    if sweep["loop"] == "device":
        from ddpg_jax.ondevice.scan import check_env

        try:
            check_env(base.get("env_id", Config().env_id))
        except ValueError as e:
            fail("[sweep].loop", f"'device': {e}")
    if sweep["sampler"] == "grid":
        points = math.prod(len(p.values) for p in space)
        if points > MAX_TRIALS:
            fail("[space]", f"a grid of {points} points is too large; allowed: at most {MAX_TRIALS} "
                 'trials (fewer values, or sampler = "random" with trials = N)')
        if sweep["trials"] is not None and sweep["trials"] != points:
            fail("[sweep].trials", f"{sweep['trials']} is invalid for a grid of {points} points; "
                 "allowed: leave it out (every point is one trial)")
        sweep["trials"] = points
    elif sweep["trials"] is None:
        fail("[sweep].trials", f"is required for sampler {sweep['sampler']!r} (a positive integer)")
    return SweepSpec(path=where, base=base, space=space, **sweep)


def _sweep_table(table: dict, stem: str, fail) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key in table:
        if key not in SWEEP_KEYS:
            fail(f"[sweep].{key}", f"unknown key; allowed: {', '.join(SWEEP_KEYS)}")
    for key, (kind, default) in SWEEP_KEYS.items():
        value = table.get(key, default)
        if value is None:
            if key == "name":
                value = stem
            elif key == "trials":
                out[key] = None
                continue
            else:
                fail(f"[sweep].{key}", "is required")
        if isinstance(value, bool) or not isinstance(value, kind):
            names = " or ".join(t.__name__ for t in (kind if isinstance(kind, tuple) else (kind,)))
            fail(f"[sweep].{key}", f"{_brief(value)} has the wrong type; allowed: {names}")
        out[key] = value
    for key, allowed in (("sampler", SAMPLERS), ("metric", METRICS), ("direction", DIRECTIONS),
                         ("loop", LOOPS)):
        if out[key] not in allowed:
            fail(f"[sweep].{key}", f"{_brief(out[key])} is unknown; allowed: {', '.join(allowed)}")
    for key in ("trials", "total_steps", "batch_trials"):
        if out[key] is not None and out[key] <= 0:
            fail(f"[sweep].{key}", f"{_brief(out[key])} is invalid; allowed: a positive integer")
    for key in ("sampler_seed", "host_baseline_runs"):
        if out[key] < 0:
            fail(f"[sweep].{key}", f"{_brief(out[key])} is invalid; allowed: a non-negative integer")
    for key, cap in INT_CAPS.items():
        if out[key] is not None and out[key] > cap:
            fail(f"[sweep].{key}", f"{_brief(out[key])} is too large; allowed: at most {cap}")
    out["seeds"] = _seeds(out["seeds"], fail)
    if not out["name"].strip() or "/" in out["name"] or len(out["name"]) > MAX_NAME:
        fail("[sweep].name", f"{_brief(out['name'])} is invalid; allowed: a non-empty name without "
             f"'/', at most {MAX_NAME} characters")
    return out


def _seeds(seeds: Any, fail) -> tuple[int, ...]:
    count = len(seeds) if isinstance(seeds, list) else _seed_count(str(seeds))
    if count > MAX_SEEDS:
        fail("[sweep].seeds", f"{_brief(seeds)} names {count} seeds; allowed: at most {MAX_SEEDS}")
    if isinstance(seeds, list):
        if not seeds or any(isinstance(s, bool) or not isinstance(s, int) or s < 0 for s in seeds):
            fail("[sweep].seeds", f"{_brief(seeds)} is invalid; allowed: e.g. \"0-7\", \"0,3,5\" or a "
                 "list of non-negative integers")
        twice = next((s for i, s in enumerate(seeds) if s in seeds[:i]), None)
        if twice is not None:
            fail("[sweep].seeds", f"{_brief(seeds)} names seed {twice} twice; allowed: each seed once")
        return tuple(seeds)
    try:
        return tuple(parse_seeds(str(seeds)))
    except ValueError as e:  # parse_seeds names the fault: "seeds='0,0' names seed 0 twice; ..."
        fail("[sweep].seeds", f"{_brief(seeds)} is invalid ({str(e).split('; ')[0]}); allowed: e.g. "
             "\"0-7\", \"0,3,5\" or a list of non-negative integers, each seed once")


def _seed_count(text: str) -> int:
    """How many seeds ``"0-7,9"`` names, at most (0 where it is not of that form)."""
    if len(text) > 10 * MAX_SEEDS:
        return len(text)  # more parts than seeds allowed
    count = 0
    for part in text.split(","):
        lo, _, hi = part.strip().partition("-")
        try:
            count += max(0, int(hi or lo) - int(lo) + 1)
        except ValueError:
            return 0  # parse_seeds names the fault
    return count


def _space(table: dict, sampler: str, base: dict, total_steps: int, fail) -> tuple[Param, ...]:
    if not table:
        fail("[space]", "is empty; allowed: at least one config field with its values")
    fields = {f.name for f in dataclasses.fields(Config)}
    params = []
    for name, value in table.items():
        key = f"[space].{name}"
        if name in RESERVED or name not in fields:
            fail(key, "is not a config field that can be searched; allowed: "
                 + ", ".join(sorted(fields - set(RESERVED))))
        param = _param(name, value, sampler, key, fail)
        for probe in param.values or (param.low, param.high):
            try:
                Config.from_dict({**base, name: probe, "total_steps": total_steps}, source="config")
            except ValueError as e:
                fail(key, str(e).removeprefix("config: "))
        params.append(param)
    return tuple(params)


def _param(name: str, value: Any, sampler: str, key: str, fail) -> Param:
    if isinstance(value, list):
        if not value:
            fail(key, "is an empty list; allowed: at least one value")
        if len(value) > MAX_VALUES:
            fail(key, f"is a list of {len(value)} values; allowed: at most {MAX_VALUES}")
        return Param(name, "grid" if sampler == "grid" else "choice", tuple(value))
    if not isinstance(value, dict):
        fail(key, f"{_brief(value)} has the wrong type; allowed: a list of values, or a table "
             "{ uniform = [lo, hi] }, { log_uniform = [lo, hi] }, { choice = [...] }")
    if sampler == "grid":
        fail(key, "a grid sweep takes lists of values only; allowed: a list, or sampler = "
             "\"random\" or \"tpe\" for distributions")
    if len(value) != 1 or next(iter(value)) not in DISTRIBUTIONS:
        fail(key, f"{_brief(value)} is not a distribution; allowed: one of {', '.join(DISTRIBUTIONS)}")
    kind, arg = next(iter(value.items()))
    if not isinstance(arg, list) or not arg:
        fail(key, f"{kind} takes a non-empty list, got {_brief(arg)}")
    if len(arg) > MAX_VALUES:
        fail(key, f"{kind} is a list of {len(arg)} values; allowed: at most {MAX_VALUES}")
    if kind == "choice":
        return Param(name, "choice", tuple(arg))
    if len(arg) != 2 or any(isinstance(v, bool) or not isinstance(v, (int, float)) for v in arg):
        fail(key, f"{kind} takes [low, high] (two numbers), got {_brief(arg)}")
    low, high = float(arg[0]), float(arg[1])
    if not low < high or (kind == "log_uniform" and low <= 0):
        fail(key, f"{kind} [{low:g}, {high:g}] is invalid; allowed: low < high"
             + (", low > 0" if kind == "log_uniform" else ""))
    return Param(name, kind, low=low, high=high)


_REPR = reprlib.Repr()
_REPR.maxstring = _REPR.maxother = _REPR.maxlong = 60
_REPR.maxlist = _REPR.maxdict = 6
_REPR.maxlevel = 3


def _brief(value: Any) -> str:
    """A repr short enough for an error line, however long or deep ``value`` is."""
    try:
        return _REPR.repr(value)
    except (ValueError, RecursionError):  # an integer over Python's digit limit
        return f"<{type(value).__name__}>"


def _cut(text: str, limit: int = 80) -> str:
    return text if len(text) <= limit else text[: limit - 3] + "..."
