"""A sweep worker: claims trials, trains them in batches, tells Optuna the results.

``run_sweep(spec, sweep_dir, url)`` opens (or creates, with every trial enqueued once)
the study and works until no trial is left: it claims up to ``batch_trials`` trials
(``storage.Claims``), lets the sampler fill in their parameters, groups them by their
structural fields, trains each group's trials x seeds as one batch of the on-device loop
where the environment has a JAX version (the host loop, one run after another,
otherwise), and tells each trial its metric (mean over seeds). Each run is an ordinary
run directory, ``SWEEP_DIR/trials/trial-NNNN/seedS``; each trial's summary is
``trial.json`` beside them.

A batch that raises is retried one trial at a time, so that one bad trial (a diverged
run, say) fails alone, recorded as failed with its error. Ctrl-C or SIGTERM stops a
worker at the next segment's end (exit 130 or 143); stopped so or otherwise (a crash, a
killed machine), it leaves its claims unfinished; the next worker takes them over and
trains those trials again from the start. Finished trials are never run again.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path
from typing import Any

import numpy as np

from ddpg_jax.atomic import write_atomic
from ddpg_jax.config import Config
from ddpg_jax.console import StopSignals, TrainingInterrupted
from ddpg_jax.hyperparams import structure_of
from ddpg_jax.runlog import read_metrics
from ddpg_jax.stats import bootstrap_ci
from ddpg_jax.sweep.children import WorkersFailed, spawn_workers, wait_for
from ddpg_jax.sweep.layout import TRIAL_SUMMARY, TRIALS_DIR, run_dir, run_name, trial_dir
from ddpg_jax.sweep.retry import Retry, StorageUnavailable, retrying
from ddpg_jax.sweep.spec import SweepSpec
from ddpg_jax.sweep.storage import Claims, default_url, open_storage, redact
from ddpg_jax.sweep.study import open_study, suggest

BASELINE_TRIAL = -1  # the claim of the host-loop baseline, taken by one worker
POLL_SECONDS = 5.0


def _write_summary(sweep_dir: Path, summary: dict[str, Any]) -> None:
    directory = trial_dir(sweep_dir, summary["number"])
    directory.mkdir(parents=True, exist_ok=True)  # a trial that failed early has none yet
    write_atomic(directory / TRIAL_SUMMARY, json.dumps(summary, indent=2, allow_nan=False) + "\n")


class Worker:
    """One process working on a study (``run_sweep`` is the entry point)."""

    def __init__(self, spec: SweepSpec, sweep_dir: Path, study, claims: Claims, *,
                 progress: bool | None, quiet: bool):
        self.spec, self.sweep_dir, self.study, self.claims = spec, sweep_dir, study, claims
        self.progress, self.quiet = progress, quiet
        self.steps, self.seconds = 0, 0.0

    def log(self, text: str) -> None:
        if not self.quiet:
            print(f"sweep {self.study.study_name}: {text}", file=sys.stderr, flush=True)

    # -- claiming --------------------------------------------------------------------
    def claim(self, k: int) -> list:
        """Up to ``k`` trials, each claimed by this worker alone, as optuna Trials."""
        import optuna
        from optuna.trial import TrialState

        storage = self.study._storage
        taken = []
        for frozen in self.study.get_trials(deepcopy=False, states=(TrialState.WAITING, TrialState.RUNNING)):
            if len(taken) == k:
                break
            fresh = frozen.state == TrialState.WAITING
            if not (self.claims.claim_new(frozen.number) if fresh else self.claims.take_over(frozen.number)):
                continue
            if fresh:
                storage.set_trial_state_values(frozen._trial_id, state=TrialState.RUNNING)
            taken.append(optuna.trial.Trial(self.study, frozen._trial_id))
        return taken

    def unfinished(self) -> int:
        from optuna.trial import TrialState

        return len(self.study.get_trials(deepcopy=False, states=(TrialState.WAITING, TrialState.RUNNING)))

    # -- training ----------------------------------------------------------------------
    def run(self) -> None:
        """Trains claimed trials until none is left. SIGINT/SIGTERM stop it at the next
        segment's end or between batches, its claims released for a rerun to take over."""
        with StopSignals() as signals:
            try:
                self.work(signals)
            except TrainingInterrupted:
                self.claims.release()
                raise

    def work(self, signals: StopSignals) -> None:
        while not signals.signum:
            trials = self.claim(self.spec.batch_trials)
            if not trials:
                if not self.unfinished():
                    break
                time.sleep(POLL_SECONDS)  # others' trials: wait, and take them over if they stop
                continue
            for group in self.groups(trials):
                if signals.signum:
                    break
                self.train_group(group)
                self.report_progress()
        if signals.signum:  # it came between two batches
            raise TrainingInterrupted(signals.signum, 0, None, self.sweep_dir, where="between batches")
        self.baseline()

    def groups(self, trials) -> list[list[tuple[Any, dict]]]:
        """The claimed trials with their parameters, grouped by the fields one on-device
        batch must share (everything but the seed and the float hyperparameters)."""
        by_key: dict[str, list] = {}
        for trial in trials:
            params = {p.name: suggest(trial, p) for p in self.spec.space}
            trial.set_user_attr("seeds", list(self.spec.seeds))
            config = self.spec.config(params, self.spec.seeds[0])
            key = json.dumps(structure_of(config), sort_keys=True)
            by_key.setdefault(key, []).append((trial, params))
        return list(by_key.values())

    def train_group(self, group) -> None:
        try:
            self.train_batch(group)
        except (TrainingInterrupted, StorageUnavailable):  # the sweep's fault, not the trials'
            raise
        except Exception as e:  # noqa: BLE001 - recorded on the trials, the sweep goes on
            if len(group) == 1:
                self.fail(group[0][0], e)
                return
            self.log(f"a batch of {len(group)} trials failed ({_one_line(e)}); retrying them one by one")
            for item in group:
                try:
                    self.train_batch([item])
                except (TrainingInterrupted, StorageUnavailable):
                    raise
                except Exception as e1:  # noqa: BLE001
                    self.fail(item[0], e1)

    def train_batch(self, group) -> None:
        spec = self.spec
        configs, names = [], []
        for trial, params in group:
            for seed in spec.seeds:
                configs.append(spec.config(params, seed))
                names.append(run_name(trial.number, seed))
        root = self.sweep_dir / TRIALS_DIR
        loop = spec.loop if spec.loop != "auto" else "device" if _on_device(configs[0]) else "host"
        self.log(f"training trials {', '.join(str(t.number) for t, _ in group)} "
                 f"({len(configs)} runs, {loop} loop)")
        t0 = time.perf_counter()
        if loop == "device":
            from ddpg_jax.ondevice.driver import train_runs

            results = train_runs(configs, root, names, overwrite=True, quiet=True,
                                 progress=self.progress, manifest=False)
        elif len(configs) == 1:  # one run: the host loop itself (bitwise `ddpg-jax train`)
            from ddpg_jax.loop import train

            results = [train(configs[0], root / names[0], overwrite=True, quiet=True,
                             progress=self.progress)]
        else:  # the group's trials x seeds in one process: the host vector loop
            from ddpg_jax.vector_loop import train_vector

            results = train_vector(configs, root, names, overwrite=True, quiet=True,
                                   progress=self.progress, manifest=False)
        seconds = time.perf_counter() - t0
        self.steps += len(configs) * spec.total_steps
        self.seconds += seconds
        batch = {"id": uuid.uuid4().hex[:12], "loop": loop, "runs": len(configs),
                 "env_steps": len(configs) * spec.total_steps, "seconds": seconds}
        per_run = iter(results)
        for trial, params in group:
            values = []
            for seed in spec.seeds:
                result = next(per_run)
                values.append(_metric(spec.metric, result, root / run_name(trial.number, seed)))
            self.tell(trial, params, values, batch)

    def tell(self, trial, params: dict, values: list[float], batch: dict) -> None:
        mean = float(np.mean(values))
        lo, hi = bootstrap_ci(values)
        summary = {"number": trial.number, "status": "complete", "params": params,
                   "seeds": list(self.spec.seeds), "metric": self.spec.metric,
                   "per_seed": values, "mean": mean, "std": float(np.std(values)),
                   "ci95": [lo, hi], "batch": batch}
        _write_summary(self.sweep_dir, summary)
        for key in ("per_seed", "std", "ci95", "batch"):
            trial.set_user_attr(key, summary[key])
        self._tell(trial, mean)
        self.claims.finish(trial.number)

    def _tell(self, trial, value: float | None = None, state=None) -> None:
        """``study.tell``, where a connection lost as the tell committed is no error: the
        retried tell finds the trial finished, by this worker (it alone holds the claim),
        as it was told."""
        import optuna
        from optuna.trial import TrialState

        try:
            self.study.tell(trial, value, state=state)
        except optuna.exceptions.UpdateFinishedTrialError:
            stored = self.study._storage.get_trial(trial._trial_id)
            if stored.state != (state or TrialState.COMPLETE) or (value is not None and stored.value != value):
                raise

    def fail(self, trial, error: Exception) -> None:
        from optuna.trial import TrialState

        message = _one_line(error)
        self.log(f"trial {trial.number} failed: {message}")
        summary = {"number": trial.number, "status": "failed", "params": trial.params,
                   "seeds": list(self.spec.seeds), "error": message}
        _write_summary(self.sweep_dir, summary)
        trial.set_user_attr("error", message)
        self._tell(trial, state=TrialState.FAIL)
        self.claims.finish(trial.number)

    def report_progress(self) -> None:
        from optuna.trial import TrialState

        trials = self.study.get_trials(deepcopy=False)
        done = sum(t.state == TrialState.COMPLETE for t in trials)
        failed = sum(t.state == TrialState.FAIL for t in trials)
        best = ""
        if done:
            b = self.study.best_trial
            best = f", best {b.value:.1f} (trial {b.number})"
        rate = self.steps / self.seconds if self.seconds else 0.0
        self.log(f"{done + failed}/{len(trials)} trials done ({failed} failed){best}, "
                 f"{rate:.0f} env steps/s")

    # -- the host-loop baseline ------------------------------------------------------------
    def baseline(self) -> None:
        """``host_baseline_runs`` host-loop processes (one per run, as many at once as
        there are CPUs) on the first completed trial's configs: the sweep's speed-up."""
        n = self.spec.host_baseline_runs
        if not n or "host_baseline" in self.study.user_attrs:
            return
        if not self.claims.claim_new(BASELINE_TRIAL):
            return
        from optuna.trial import TrialState

        done = [t for t in self.study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))]
        if not done:
            return
        first = min(done, key=lambda t: t.number)
        root = self.sweep_dir / "host_baseline"
        configs = [run_dir(self.sweep_dir, first.number, s) / "config.json"
                   for s in self.spec.seeds]
        configs = (configs * n)[:n]
        parallel = max(1, min(n, os.cpu_count() or 1))
        self.log(f"host-loop baseline: {n} runs, {parallel} processes at a time")
        t0 = time.perf_counter()
        running: list[subprocess.Popen] = []
        for i, config in enumerate(configs):
            while len(running) >= parallel:
                running.pop(0).wait()
            running.append(subprocess.Popen(
                [sys.executable, "-m", "ddpg_jax.cli", "train", "--config", str(config), "--run-dir",
                 str(root / f"run{i}"), "--overwrite", "--no-progress"],
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        codes = [p.wait() for p in running]
        seconds = time.perf_counter() - t0
        if any(codes):
            self.log(f"host-loop baseline failed (exit status {codes}); no speed-up recorded")
            return
        steps = n * self.spec.total_steps
        record = {"runs": n, "processes_at_once": parallel, "env_steps": steps, "seconds": seconds,
                  "aggregate_steps_per_second": steps / seconds, "trial": first.number,
                  "sweep_aggregate_steps_per_second": self.steps / self.seconds if self.seconds else None}
        self.study.set_user_attr("host_baseline", record)
        write_atomic(self.sweep_dir / "host_baseline.json", json.dumps(record, indent=2) + "\n")
        self.log(f"host loop: {record['aggregate_steps_per_second']:.0f} env steps/s in all")
        self.claims.finish(BASELINE_TRIAL)


def _on_device(config: Config) -> bool:
    """Whether ``config``'s environment (its frames, for a pixel config) has a JAX version,
    so ``loop = "auto"`` trains its trials on the device."""
    from ddpg_jax.ondevice.scan import check_env

    try:
        check_env(config.env_id, config.pixels)
    except ValueError:
        return False
    return True


def _metric(metric: str, result: dict[str, Any], run_dir: Path) -> float:
    """``final_return``: the final policy's Gymnasium evaluation (eval.json); ``auc``: the
    area under the evaluation curve over the run, per step (the mean return)."""
    if metric == "final_return":
        return float(result["mean_return"])
    evals = [r for r in read_metrics(run_dir) if r["kind"] == "eval"]
    steps = np.array([e["step"] for e in evals], np.float64)
    returns = np.array([e["mean_return"] for e in evals], np.float64)
    if len(steps) < 2:
        return float(returns.mean())
    return float(np.trapezoid(returns, steps) / (steps[-1] - steps[0]))


def _one_line(e: Exception) -> str:
    text = str(e).splitlines()[0] if str(e) else ""
    return f"{type(e).__name__}: {text}" if text else type(e).__name__


def run_sweep(spec: SweepSpec, sweep_dir: str | Path, url: str, *, study_name: str | None = None,
              workers: int = 1, progress: bool | None = None, quiet: bool = False,
              stale_seconds: float | None = None,
              password_file: str | Path | None = None) -> dict[str, Any]:
    """Works on the sweep until every trial has finished (here or in other workers).

    ``workers > 1`` starts that many more worker processes on the same storage. The
    password, if any, goes to them the way it came: as ``password_file`` where one is
    given, in the environment otherwise; never on their command line.

    Raises:
      WorkersFailed: another worker process exited with an error.
      StorageUnavailable: the storage was lost for longer than ``retry.retry_seconds()``.

    Returns:
      ``{"study", "storage", "complete", "failed", "best"}``.
    """
    from optuna.trial import TrialState

    sweep_dir = Path(sweep_dir)
    name = study_name or spec.name
    def say(text: str) -> None:
        if not quiet:
            print(f"sweep {name}: {text}", file=sys.stderr, flush=True)

    retry = Retry(url, log=say)  # every storage call from here on rides out a lost connection
    remote = not url.startswith("sqlite")
    storage = open_storage(url) if remote else None  # unreachable: nothing is written
    sweep_dir.mkdir(parents=True, exist_ok=True)
    storage = retrying(storage or open_storage(url), retry)
    study = open_study(spec, storage, name)
    shown = None if url == default_url(sweep_dir) else redact(url)  # None: study.db here
    write_atomic(sweep_dir / "sweep.json", json.dumps(
        {"study": name, "storage": shown, "sweep_file": spec.path}, indent=2) + "\n")
    children = spawn_workers(workers - 1, spec, sweep_dir, url, name, stale_seconds, password_file)
    kwargs = {} if stale_seconds is None else {"stale_seconds": stale_seconds}
    try:
        with Claims(storage, name, retry=retry, **kwargs) as claims:
            Worker(spec, sweep_dir, study, claims, progress=progress, quiet=quiet).run()
    except TrainingInterrupted as e:
        if e.signum == signal.SIGTERM:  # SIGINT from a terminal reaches them already
            for c in children:
                if c.poll() is None:
                    c.send_signal(signal.SIGTERM)
        raise
    finally:
        codes, signum = wait_for(children)
    if signum:  # it came after this worker's last batch, while the others finished theirs
        raise TrainingInterrupted(signum, 0, None, sweep_dir, where="while the other workers finished")
    if any(codes):
        raise WorkersFailed(f"{sum(bool(c) for c in codes)} of the {len(children)} other workers "
                            f"failed (exit status {codes}; their errors are above)")
    trials = study.get_trials(deepcopy=False)
    complete = [t for t in trials if t.state == TrialState.COMPLETE]
    best = None
    if complete:
        b = study.best_trial
        best = {"number": b.number, "value": b.value, "params": b.params}
    return {"study": name, "storage": redact(url), "complete": len(complete),
            "failed": sum(t.state == TrialState.FAIL for t in trials), "best": best}
