"""``ddpg-jax report SWEEP_DIR``: a Markdown report of a sweep, with its figures.

From the study (Optuna's storage) and the trials' run directories:

- a table of every trial: its parameters, the metric's mean over seeds with a 95%
  bootstrap confidence interval, the seeds and the status (a failed trial's error);
- ``curves.png``: the evaluation curves of the best trials, the interquartile mean across
  seeds with a 95% stratified-bootstrap band (Agarwal et al., 2021);
- ``params.png``: each searched parameter against the metric (trial means with CIs);
- per run of the best trial: final return, best evaluation, steps to -200 (Pendulum);
- throughput: the sweep's aggregate env steps/s against the host-loop baseline measured
  in the same sweep (``host_baseline_runs``), where it ran.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from ddpg_jax.atomic import atomic_open, write_atomic
from ddpg_jax.runlog import read_metrics
from ddpg_jax.stats import first_step_at_or_above, iqm, iqm_curve_band
from ddpg_jax.sweep.layout import run_dir
from ddpg_jax.sweep.storage import redact
from ddpg_jax.sweep.study import load_sweep

BEST_CURVES = 3


def _curves(sweep_dir: Path, number: int, seeds: list[int]):
    """The evaluation curves of one trial's runs that are here: steps, [runs, points]."""
    steps, rows = None, []
    for seed in seeds:
        run = run_dir(sweep_dir, number, seed)
        if not (run / "metrics.jsonl").exists():
            continue
        evals = [r for r in read_metrics(run) if r["kind"] == "eval"]
        s = [e["step"] for e in evals]
        if steps is None:
            steps = s
        if s == steps:
            rows.append([e["mean_return"] for e in evals])
    return steps, np.array(rows, np.float64)


def _n(count: int, noun: str) -> str:
    return f"{count} {noun}" + ("" if count == 1 else "es" if noun.endswith("ch") else "s")


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.4g}"
    return str(value)


def _median_to_200(sweep_dir: Path, trial) -> str:
    """Median over the trial's runs of the steps to first reach -200 (Pendulum's "learned
    to swing up and hold"), with how many runs got there."""
    steps = []
    seeds = trial.user_attrs.get("seeds", [])
    for seed in seeds:
        run = run_dir(sweep_dir, trial.number, seed)
        if not (run / "metrics.jsonl").exists():
            return ""
        evals = [r for r in read_metrics(run) if r["kind"] == "eval"]
        steps.append(first_step_at_or_above([e["step"] for e in evals], [e["mean_return"] for e in evals], -200.0))
    reached = [s for s in steps if s is not None]
    if len(reached) * 2 <= len(steps):
        return f"never ({len(reached)}/{len(steps)})"
    return f"{float(np.median([math.inf if s is None else s for s in steps])):.0f} ({len(reached)}/{len(steps)})"


def write_report(sweep_dir: str | Path, out: str | Path | None = None, *, url: str | None = None,
                 study_name: str | None = None, curves: int = BEST_CURVES,
                 notes: str | Path | None = None, password_file: str | Path | None = None) -> Path:
    """Writes ``OUT/README.md``, ``OUT/curves.png`` and ``OUT/params.png`` (default
    ``OUT``: ``SWEEP_DIR/report``) with the learning curves of the ``curves`` best trials;
    returns the Markdown file's path. ``notes``: a Markdown file (a reading of the
    results) put in after the summary, so a regenerated report keeps it.
    ``password_file``: the storage's password, where ``url`` is None (sweep.json's)."""
    from optuna.trial import TrialState

    sweep_dir = Path(sweep_dir)
    out = Path(out) if out is not None else sweep_dir / "report"
    out.mkdir(parents=True, exist_ok=True)
    study, info = load_sweep(sweep_dir, url, study_name, password_file)
    spec = study.user_attrs.get("ddpg_jax_spec", {})
    maximize = spec.get("direction", "maximize") == "maximize"
    trials = study.get_trials(deepcopy=False)
    names = [p["name"] for p in spec.get("space", [])]
    complete = sorted((t for t in trials if t.state == TrialState.COMPLETE),
                      key=lambda t: -t.value if maximize else t.value)
    failed = [t for t in trials if t.state == TrialState.FAIL]
    metric = spec.get("metric", "final_return")

    lines = [f"# Sweep `{study.study_name}`", "",
             f"Sweep file `{info.get('sweep_file')}`; storage "
             + (f"`{redact(info['storage'])}`. " if info.get("storage") else "SQLite, `study.db` in the sweep directory. ")
             + f"{spec.get('sampler', '?')} search, {_n(len(trials), 'trial')} x {_n(len(spec.get('seeds', [])), 'seed')} "
             f"({spec.get('seeds')}), {spec.get('total_steps')} env steps per run; metric "
             f"`{metric}` ({'higher' if maximize else 'lower'} is better): "
             + ("the final policy's return in Gymnasium (eval.json)" if metric == "final_return"
                else "the area under the evaluation curve per step (its mean return)") + ".", "",
             f"{len(complete)} complete, {len(failed)} failed, "
             f"{len(trials) - len(complete) - len(failed)} not finished.", ""]
    if spec.get("base"):
        lines += ["Base config (the defaults otherwise): "
                  + ", ".join(f"`{k} = {v}`" for k, v in spec["base"].items()) + ".", ""]
    if notes is not None:
        lines += [Path(notes).read_text(encoding="utf-8").rstrip(), ""]
    lines += _throughput(study.user_attrs.get("host_baseline"), trials)
    if complete:
        best = complete[0]
        lines += ["## Best trial", "",
                  f"Trial {best.number}: {metric} {best.value:.2f} "
                  f"[{best.user_attrs['ci95'][0]:.2f}, {best.user_attrs['ci95'][1]:.2f}] with "
                  + ", ".join(f"`{k} = {_fmt(v)}`" for k, v in best.params.items()) + ".", ""]
        lines += _runs_table(sweep_dir, best, out / "best_runs.png")
        _plot_curves(sweep_dir, complete[:curves], out / "curves.png")
        lines += ["## Learning curves of the best trials", "",
                  "Interquartile mean across seeds of the deterministic evaluation, with the "
                  "95% stratified-bootstrap band (Agarwal et al., 2021).", "",
                  "![learning curves](curves.png)", ""]
        if names and len(complete) >= 4:
            lines += _importance(study, complete, names)
        if names and len(complete) > 1:
            _plot_params(complete, names, spec, out / "params.png", metric)
            lines += ["## Each parameter against the metric", "",
                      "Each point is a trial: its mean over seeds, with its 95% bootstrap CI.", "",
                      "![parameters](params.png)", ""]
    pendulum = spec.get("base", {}).get("env_id", "Pendulum-v1") == "Pendulum-v1"
    lines += ["## All trials", "", "Sorted by the metric; CI: 95% percentile bootstrap over seeds."
              + (" Steps to -200: the median over seeds of the first evaluation at or above "
                 "-200 (runs that got there / runs)." if pendulum else ""), "",
              "| trial | " + " | ".join(names) + f" | {metric} | 95% CI |"
              + (" steps to -200 |" if pendulum else "") + " seeds | status |",
              "|---:|" + "---:|" * len(names) + "---:|---|" + ("---:|" if pendulum else "") + "---|---|"]
    for t in complete + failed + [t for t in trials if t not in complete and t not in failed]:
        params = " | ".join(_fmt(t.params.get(n, "")) for n in names)
        if t.state == TrialState.COMPLETE:
            lo, hi = t.user_attrs["ci95"]
            value, ci, status = f"{t.value:.2f}", f"[{lo:.2f}, {hi:.2f}]", "complete"
        else:
            value, ci = "", ""
            status = t.state.name.lower()
            if t.user_attrs.get("error"):
                status += ": " + t.user_attrs["error"].replace("|", "\\|")[:120]
        to200 = f" {_median_to_200(sweep_dir, t) if t.state == TrialState.COMPLETE else ''} |" if pendulum else ""
        lines.append(f"| {t.number} | {params} | {value} | {ci} |{to200} {len(t.user_attrs.get('seeds', []))} | {status} |")
    lines.append("")
    path = out / "README.md"
    write_atomic(path, "\n".join(lines))
    return path


def _ranks(x: np.ndarray) -> np.ndarray:
    """Ranks from 0, ties given their mean rank (as Spearman's ρ needs)."""
    order = np.argsort(x, kind="stable")
    ranks = np.empty(len(x), np.float64)
    ranks[order] = np.arange(len(x))
    for value in np.unique(x):
        tied = x == value
        ranks[tied] = ranks[tied].mean()
    return ranks


def _importance(study, complete, names: list[str]) -> list[str]:
    """Optuna's fANOVA importances and each numeric parameter's Spearman ρ with the metric."""
    import optuna

    try:
        importances = optuna.importance.get_param_importances(study)
    except Exception:  # noqa: BLE001 - e.g. a parameter with one value only
        importances = {}
    y = _ranks(np.array([t.value for t in complete], np.float64))
    rows = ["## Which parameters matter", "",
            "fANOVA importance (Optuna's `get_param_importances`, over the completed trials: "
            "the share of the metric's variance each parameter explains) and Spearman's rank "
            "correlation ρ of the parameter with the metric (numeric parameters).", "",
            "| parameter | importance | Spearman ρ |", "|---|---:|---:|"]
    for name in sorted(names, key=lambda n: -importances.get(n, 0.0)):
        values = [t.params.get(name) for t in complete]
        rho = ""
        if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values) and len(set(values)) > 1:
            r = np.corrcoef(_ranks(np.array(values, np.float64)), y)[0, 1]
            rho = f"{r:+.2f}"
        rows.append(f"| {name} | {importances.get(name, float('nan')):.2f} | {rho} |")
    return rows + [""]


def _throughput(baseline: dict | None, trials) -> list[str]:
    batches = {}
    for t in trials:
        b = t.user_attrs.get("batch")
        if b:
            batches[b["id"]] = b
    if not batches:
        return []
    steps = sum(b["env_steps"] for b in batches.values())
    seconds = sum(b["seconds"] for b in batches.values())
    loops = sorted({b["loop"] for b in batches.values()})
    lines = ["## Throughput", "",
             f"{_n(len(batches), 'batch')} ({', '.join(loops)} loop), {steps} env steps in "
             f"{seconds:.0f} s of training (compile and the final Gymnasium evaluations "
             f"included): **{steps / seconds:.0f} env steps/s** in all."]
    if baseline:
        ratio = (steps / seconds) / baseline["aggregate_steps_per_second"]
        lines += [f"The host loop, one process per run ({baseline['runs']} runs of trial "
                  f"{baseline['trial']}, {baseline['processes_at_once']} processes at a time), "
                  f"measured in the same sweep: {baseline['aggregate_steps_per_second']:.0f} env "
                  f"steps/s in all, so the batched sweep ran **{ratio:.2f}x** as fast."]
    return lines + [""]


def _runs_table(sweep_dir: Path, trial, figure: Path) -> list[str]:
    rows = ["| seed | final return | best evaluation | steps to -200 |", "|---:|---:|---:|---:|"]
    finals, reached = [], []
    for seed, final in zip(trial.user_attrs.get("seeds", []), trial.user_attrs.get("per_seed", []), strict=False):
        run = run_dir(sweep_dir, trial.number, seed)
        best, to200 = "", ""
        if (run / "metrics.jsonl").exists():
            evals = [r for r in read_metrics(run) if r["kind"] == "eval"]
            best = f"{max(e['mean_return'] for e in evals):.1f}"
            first = first_step_at_or_above([e["step"] for e in evals], [e["mean_return"] for e in evals], -200.0)
            to200 = "never" if first is None else str(first)
            reached.append(first)
        finals.append(final)
        rows.append(f"| {seed} | {final:.1f} | {best} | {to200} |")
    _plot_runs(finals, reached, figure)
    return ["Its runs (the metric per seed; steps to -200: the first evaluation at or above "
            f"-200). IQM of the metric: {iqm(finals):.2f}.", "", *rows, "",
            "![the best trial's runs](best_runs.png)", ""]


def _plot_runs(finals: list[float], reached: list[int | None], path: Path) -> None:
    """The distribution over seeds of the best trial's metric and steps to -200."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [("metric per seed", finals)]
    if reached and any(r is not None for r in reached):
        panels.append(("steps to -200 per seed", [r for r in reached if r is not None]))
    fig, axes = plt.subplots(1, len(panels), figsize=(4.5 * len(panels), 2.6), squeeze=False)
    rng = np.random.default_rng(0)
    for ax, (title, values) in zip(axes.ravel(), panels, strict=True):
        v = np.asarray(values, np.float64)
        ax.scatter(v, rng.uniform(-0.2, 0.2, v.size), alpha=0.7)
        ax.axvline(iqm(v), color="k", lw=1, label=f"IQM {iqm(v):.1f}")
        ax.axvline(float(np.median(v)), color="k", ls=":", lw=1, label=f"median {np.median(v):.1f}")
        ax.set_yticks([])
        ax.set_title(title)
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3, axis="x")
    fig.tight_layout()
    with atomic_open(path) as f:
        fig.savefig(f, format="png", dpi=100)
    plt.close(fig)


def _plot_curves(sweep_dir: Path, trials, path: Path) -> None:
    """Left: whole runs; right: the last three quarters, zoomed on where the curves end up."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2))
    late = []
    for t in trials:
        steps, curves = _curves(sweep_dir, t.number, t.user_attrs.get("seeds", []))
        if steps is None or not len(curves):
            continue
        mid, lo, hi = iqm_curve_band(curves)
        label = f"trial {t.number} ({t.value:.1f}): " + ", ".join(f"{k}={_fmt(v)}" for k, v in t.params.items())
        for ax in axes:
            ax.plot(steps, mid, label=label[:90])
            ax.fill_between(steps, lo, hi, alpha=0.2)
        keep = np.asarray(steps) >= 0.25 * steps[-1]
        late += [lo[keep].min(), hi[keep].max()]
    if late:
        pad = 0.05 * (max(late) - min(late) + 1e-9)
        axes[1].set_ylim(min(late) - pad, max(late) + pad)
        axes[1].set_xlim(0.25 * max(steps), max(steps))
    axes[0].set_title("Best trials: IQM across seeds, 95% stratified-bootstrap band")
    axes[1].set_title("the same, last three quarters")
    for ax in axes:
        ax.set_xlabel("env steps")
        ax.set_ylabel("evaluation return")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    with atomic_open(path) as f:
        fig.savefig(f, format="png", dpi=110)
    plt.close(fig)


def _plot_params(trials, names: list[str], spec: dict, path: Path, metric: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    kinds = {p["name"]: p["kind"] for p in spec.get("space", [])}
    cols = min(4, len(names))
    rows = math.ceil(len(names) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.3 * cols, 2.8 * rows), squeeze=False)
    y = np.array([t.value for t in trials])
    err = np.array([[t.value - t.user_attrs["ci95"][0], t.user_attrs["ci95"][1] - t.value] for t in trials]).T
    for ax, name in zip(axes.ravel(), names, strict=False):
        values = [t.params.get(name) for t in trials]
        numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)
        if numeric:
            x = np.array(values, np.float64)
        else:
            labels = sorted({str(v) for v in values})
            x = np.array([labels.index(str(v)) for v in values], np.float64)
            ax.set_xticks(range(len(labels)), labels)
        ax.errorbar(x, y, yerr=err, fmt="o", ms=4, alpha=0.7, capsize=2)
        if numeric and (kinds.get(name) == "log_uniform" or (x.min() > 0 and x.max() / x.min() >= 10)):
            ax.set_xscale("log")
            ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.set_xlabel(name)
        ax.set_ylabel(metric)
        ax.grid(alpha=0.3)
    for ax in axes.ravel()[len(names):]:
        ax.set_visible(False)
    fig.tight_layout()
    with atomic_open(path) as f:
        fig.savefig(f, format="png", dpi=100)
    plt.close(fig)
