"""Golden runs in float64: short on-device runs pinned on every machine, within a tolerance.

``test_golden.py`` pins the host loop bit for bit, on the CPUs it was recorded on only.
This file pins the numbers everywhere and is never skipped: three short runs of
``ondevice.scan.train`` (the train step, both replay buffers with n-step returns, the
noise, the twin-critic and TD3 switches, the JAX Pendulum and the evaluation, under one
``jit``) in float64. There the kernels' rounding, which differs between machines, moves the
results far less than any change of the arithmetic does. Each run's episode and evaluation
returns, logged losses, update count and final agent state are compared with
``tests/golden/float64.json``. The agent state (parameters, targets, Adam moments) is
compared group by group as a distribution of values (order statistics and sums), so a
change of the state's layout alone (e.g. critics stacked instead of named ``critic2_*``)
keeps the record; the twin's groups fold into the critic's.

``TOLERANCES`` bound ``|got - recorded| / scale`` per case (scale: the recorded curve's
largest magnitude, or the group's largest value and its sums; see ``differences``). They
come from ``--diff`` runs of the recorded code under settings that change the kernels on
one CPU: XLA flags (``--xla_cpu_max_isa=AVX`` and ``SSE4_2``, fast math, XNNPACK, oneDNN,
YNN dot fusion; ``--xla_cpu_use_thunk_runtime=false`` is ignored by this jaxlib), one
core, one and two host devices with the run batched (``--batched``), and one jitted call
per step (``--stepwise``). Largest differences seen: default 6.5e-14 (fast math; the
others under 2e-14), td3 1.0e-14 (one core), per_nstep3 9.6e-10 (fast math; the others
under 1.4e-10): prioritized replay amplifies rounding, as the importance weights divide by
the smallest priority's. The bounds are 1e-10, 1e-10 and 1e-7, more than 100 times those.
A change of the arithmetic shows well above them: every reward scaled by 1 + 1e-8 moves
the record by 7e-8 (default), 0.13 (per_nstep3) and 3e-8 (td3); by 1 + 1e-12, by 7e-12,
2e-8 and 3e-12 (under the bounds: changes of rounding's size pass).

Record the values (when a change alters the numbers on purpose, in the same commit)::

    python tests/test_golden_float64.py --write

Print this machine's and these settings' differences from the record (no writing)::

    XLA_FLAGS=--xla_cpu_enable_fast_math=true python tests/test_golden_float64.py --diff
    XLA_FLAGS=--xla_force_host_platform_device_count=2 python tests/test_golden_float64.py --diff --batched
    python tests/test_golden_float64.py --diff --stepwise
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

GOLDEN = Path(__file__).with_name("golden") / "float64.json"
# The largest relative difference each case may show (see the module docstring).
TOLERANCES = {"default": 1e-10, "per_nstep3": 1e-7, "td3": 1e-10}
SEED = 0
# Short runs: 400 env steps (two Pendulum episodes, about 270 updates), the losses every 50 steps,
# one evaluation at the end; otherwise the default config.
BASE = {"total_steps": 400, "log_every": 50, "eval_every": 0, "checkpoint_every": 0}
CASES = {
    "default": {},
    "per_nstep3": {"buffer": "prioritized", "n_step": 3},
    "td3": {"twin_critics": True, "target_policy_noise": 0.2, "policy_delay": 2,
            "noise": "gaussian", "noise_decay_steps": 300, "lr_decay_steps": 200},
}
QUANTILES = 32  # order statistics k / QUANTILES of each group's sorted values, k = 0..QUANTILES


def config_of(name: str):
    from ddpg_jax.config import Config

    return Config(**BASE, **CASES[name])


def run(name: str, mode: str = "jit"):
    """The case's ``ondevice.scan.Result`` in float64 (call inside ``jax.enable_x64``).

    ``mode``: ``"jit"`` (as the device loop runs it), ``"stepwise"`` (one jitted call per
    step) or ``"batched"`` (run 0 of ``train_many`` over two seeds: the runs axis is sharded
    where there are two devices)."""
    import jax
    import jax.numpy as jnp

    from ddpg_jax.ondevice.scan import seed_keys, train, train_many

    config, key = config_of(name), jax.random.PRNGKey(SEED)
    if mode == "stepwise":
        return _stepwise(config, key)
    if mode == "batched":
        return jax.tree.map(lambda x: x[0], train_many(config, seed_keys([SEED, SEED + 1]),
                                                      dtype=jnp.float64))
    return jax.jit(lambda k: train(config, k, dtype=jnp.float64))(key)


def _stepwise(config, key):
    """``train``'s result from one jitted call per environment step (the step compiled on
    its own instead of inside the run's scan)."""
    import jax
    import jax.numpy as jnp

    from ddpg_jax.ondevice.scan import Result, make_runner

    runner = make_runner(config, dtype=jnp.float64)
    advance = jax.jit(lambda c: runner.advance(c, 1))
    carry, outs = jax.jit(runner.init)(key), []
    for _ in range(config.total_steps):
        carry, out = advance(carry)
        outs.append(out)
    out = jax.tree.map(lambda *xs: np.concatenate(xs), *outs)
    evaluation = jax.jit(runner.evaluate)(runner.ts.agent.policy_of(carry.train.agent))
    episode_ends = np.flatnonzero(out.done)
    logged = np.arange(config.log_every, config.total_steps + 1, config.log_every) - 1
    losses = np.stack([out.critic_loss, out.actor_loss, out.q_mean], -1)[logged]
    return Result(None, jax.tree.map(lambda x: x[None], evaluation), out.episode_return[episode_ends],
                  None, losses, carry.train)


def fingerprint(values: np.ndarray) -> dict[str, Any]:
    """A group's values as a distribution: count, sums and order statistics (each order
    statistic moves by at most the largest change of any value, whatever the layout)."""
    x = np.sort(np.asarray(values, np.float64).ravel())
    ranks = np.round(np.arange(QUANTILES + 1) * (x.size - 1) / QUANTILES).astype(int)
    return {"count": int(x.size), "sum": float(x.sum()), "abs_sum": float(np.abs(x).sum()),
            "norm": float(np.sqrt(np.sum(x * x))), "quantiles": x[ranks].tolist()}


def state_groups(agent_state) -> dict[str, np.ndarray]:
    """The agent state's float values by field, the twin critic's folded into the critic's."""
    import jax

    groups: dict[str, list[np.ndarray]] = {}
    for field, sub in agent_state._asdict().items():
        leaves = [np.asarray(x) for x in jax.tree.leaves(sub)]
        leaves = [x.ravel() for x in leaves if np.issubdtype(x.dtype, np.floating)]
        if leaves:
            groups.setdefault(field.replace("critic2", "critic"), []).extend(leaves)
    return {k: np.concatenate(v) for k, v in groups.items()}


def summary(result) -> dict[str, Any]:
    """What the record keeps of a run: curves as lists, the update count, the state's groups."""
    done = np.asarray(result.episode_done, bool)  # the finished episodes' returns, in order
    curves = {"episode_returns": np.asarray(result.episode_returns)[done],
              "eval_returns": result.eval.returns,
              "eval_abs_torque": result.eval.extras["pendulum_mean_abs_torque"],
              "losses": result.losses}
    return {
        "curves": {k: np.asarray(v, np.float64).ravel().tolist() for k, v in curves.items()},
        "updates": int(result.state.agent.step),
        "env_steps": int(result.state.env_steps),
        "state": {k: fingerprint(v) for k, v in sorted(state_groups(result.state.agent).items())},
    }


def _rel(got, want, scale: float) -> float:
    got, want = np.asarray(got, np.float64), np.asarray(want, np.float64)
    if got.shape != want.shape:
        return float("inf")
    return float(np.max(np.abs(got - want), initial=0.0) / max(scale, 1e-300))


def differences(got: dict[str, Any], want: dict[str, Any]) -> dict[str, float]:
    """Relative difference of each recorded item (inf: a count, shape or group differs).

    A curve's scale is its largest recorded magnitude; a state group's order statistics
    are scaled by its largest magnitude, its sums by its sum of magnitudes."""
    out = {f"curve {k}": _rel(got["curves"].get(k, []), v, np.max(np.abs(v), initial=0.0))
           for k, v in want["curves"].items()}
    for k in ("updates", "env_steps"):
        out[k] = 0.0 if got[k] == want[k] else float("inf")
    for name in sorted(set(got["state"]) | set(want["state"])):
        g, w = got["state"].get(name), want["state"].get(name)
        if g is None or w is None or g["count"] != w["count"]:
            out[f"state {name}"] = float("inf")
            continue
        q = np.asarray(w["quantiles"])
        out[f"state {name}"] = max(
            _rel(g["quantiles"], q, np.max(np.abs(q))),
            *(_rel(g[s], w[s], w["abs_sum"]) for s in ("sum", "abs_sum")),
            _rel(g["norm"], w["norm"], w["norm"]))
    return out


def recorded() -> dict[str, Any]:
    return json.loads(GOLDEN.read_text())


# The default case is in the quick subset; the other two compile longer programs.
@pytest.mark.parametrize("name", [n if n == "default" else pytest.param(n, marks=pytest.mark.slow)
                                  for n in sorted(CASES)])
def test_float64_run_matches_the_record(name):
    import jax

    case = recorded()["cases"][name]
    assert case["config"] == {**BASE, **CASES[name]}, (
        f"{name}'s config differs from the record's; rerun: python tests/test_golden_float64.py --write")
    with jax.enable_x64(True):
        got = summary(run(name))
    diffs = differences(got, case["values"])
    worst = max(diffs, key=diffs.get)
    assert diffs[worst] <= TOLERANCES[name], (
        f"{name}: {worst} differs from the record by {diffs[worst]:.3g} relative "
        f"(tolerance {TOLERANCES[name]:g}); the largest: "
        f"{sorted(diffs.items(), key=lambda kv: -kv[1])[:4]}")


def _summaries(mode: str) -> dict[str, dict[str, Any]]:
    import jax

    with jax.enable_x64(True):
        return {name: summary(run(name, mode)) for name in sorted(CASES)}


def main(argv: list[str]) -> None:
    import os

    os.environ.setdefault("JAX_PLATFORMS", "cpu")
    usage = ("usage: python tests/test_golden_float64.py --write                       (record)\n"
             "       python tests/test_golden_float64.py --diff [--stepwise | --batched]  (compare)")
    if argv == ["--write"]:
        import jax

        golden = {"note": "written by python tests/test_golden_float64.py --write",
                  "jax": jax.__version__, "seed": SEED,
                  "cases": {name: {"config": {**BASE, **CASES[name]}, "values": values}
                            for name, values in _summaries("jit").items()}}
        GOLDEN.write_text(json.dumps(golden, indent=1, sort_keys=True) + "\n")
        print(f"wrote {GOLDEN}")
    elif argv[:1] == ["--diff"] and argv[1:] in ([], ["--stepwise"], ["--batched"]):
        import jax

        mode = argv[1][2:] if argv[1:] else "jit"
        cases = recorded()["cases"]
        for name, got in _summaries(mode).items():
            diffs = differences(got, cases[name]["values"])
            worst = max(diffs, key=diffs.get)
            print(f"{name:12s} {mode:8s} devices={jax.device_count()} worst {diffs[worst]:.3e} "
                  f"({worst}; tolerance {TOLERANCES[name]:g})")
    else:
        sys.exit(usage)


if __name__ == "__main__":
    main(sys.argv[1:])
