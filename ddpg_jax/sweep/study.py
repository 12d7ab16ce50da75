"""The Optuna study of a sweep: its sampler, its creation (every trial enqueued once, by
exactly one worker), the check that a continued study was made from the same sweep file,
a trial's suggestion of one parameter, and the study of a sweep directory loaded again."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from pathlib import Path
from typing import Any

from ddpg_jax.config import Config
from ddpg_jax.sweep.spec import Param, SweepSpec
from ddpg_jax.sweep.storage import (
    PASSWORD_ENV,
    default_url,
    open_storage,
    redact,
    resolve_url,
    without_password,
)


def fingerprint(spec: SweepSpec) -> dict[str, Any]:
    """What must match for a study to be continued by this sweep file."""
    return {"base": spec.base, "space": [dataclasses.asdict(p) for p in spec.space],
            "sampler": spec.sampler, "trials": spec.trials, "seeds": list(spec.seeds),
            "total_steps": spec.total_steps, "metric": spec.metric, "direction": spec.direction,
            "loop": spec.loop}


def _sampler(spec: SweepSpec):
    import optuna

    if spec.sampler == "tpe":
        return optuna.samplers.TPESampler(seed=spec.sampler_seed)
    return optuna.samplers.RandomSampler(seed=spec.sampler_seed)  # grid: every value is fixed


def open_study(spec: SweepSpec, storage, name: str, wait_seconds: float = 120.0):
    """The study ``name``: created with all its trials enqueued by exactly one worker,
    loaded by the others (who wait for the enqueueing to finish).

    Raises:
      ValueError: the study exists but was made from a different sweep file.
    """
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    try:
        study = optuna.create_study(storage=storage, study_name=name, direction=spec.direction,
                                    sampler=_sampler(spec))
        study.set_user_attr("ddpg_jax_spec", fingerprint(spec))
        for point in (spec.grid() if spec.sampler == "grid" else [{}] * spec.trials):
            study.enqueue_trial(point)
        study.set_user_attr("ddpg_jax_enqueued", spec.trials)
        return study
    except optuna.exceptions.DuplicatedStudyError:
        pass
    study = optuna.load_study(study_name=name, storage=storage, sampler=_sampler(spec))
    deadline = time.monotonic() + wait_seconds
    while "ddpg_jax_enqueued" not in study.user_attrs:
        if time.monotonic() > deadline:
            raise ValueError(f"study {name!r} exists but its trials were never enqueued (the "
                             "worker that created it stopped first); allowed: --study NEW_NAME")
        time.sleep(0.5)
    theirs = study.user_attrs.get("ddpg_jax_spec")
    if theirs != json.loads(json.dumps(fingerprint(spec))):
        differ = [k for k in fingerprint(spec) if (theirs or {}).get(k) != json.loads(json.dumps(fingerprint(spec)))[k]]
        raise ValueError(f"study {name!r} was made from another sweep file (it differs in "
                         f"{', '.join(differ) or 'its origin'}); allowed: the same sweep file, "
                         "or --study NEW_NAME for a new study")
    return study


def suggest(trial, p: Param) -> Any:
    """The value of ``p`` for ``trial``: categorical for a grid or a choice, an integer
    range for an integer field, a float range otherwise (log-scaled for log_uniform)."""
    integer = isinstance(getattr(Config(), p.name), int) and not isinstance(getattr(Config(), p.name), bool)
    if p.kind in ("grid", "choice"):
        return trial.suggest_categorical(p.name, list(p.values))
    if integer:
        return trial.suggest_int(p.name, math.ceil(p.low), math.floor(p.high), log=p.kind == "log_uniform")
    return trial.suggest_float(p.name, p.low, p.high, log=p.kind == "log_uniform")


def load_sweep(sweep_dir: Path, url: str | None = None, study_name: str | None = None,
               password_file: str | Path | None = None):
    """The study of the sweep in ``sweep_dir`` and its sweep.json: on ``url``, or on the
    storage sweep.json names (the password, where it needs one, from ``password_file`` or
    $DDPG_JAX_STORAGE_PASSWORD).

    Raises:
      ValueError: no sweep directory, or no password for a storage that needs one.
    """
    import optuna

    sweep_dir = Path(sweep_dir)
    info_path = sweep_dir / "sweep.json"
    if not info_path.exists():
        raise ValueError(f"{str(sweep_dir)!r} is not a sweep directory (no sweep.json); allowed: "
                         "the --dir of a ddpg-jax sweep")
    info = json.loads(info_path.read_text())
    if url is None and info["storage"] is None:
        url = default_url(sweep_dir)
    elif url is None:
        stored, had_password = without_password(info["storage"])
        if had_password and password_file is None and not os.environ.get(PASSWORD_ENV):
            raise ValueError(f"the sweep's storage {redact(stored)} needs a password; allowed: "
                             f"${PASSWORD_ENV} or --storage-password-file")
        url = resolve_url(stored, sweep_dir, password_file)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    return optuna.load_study(study_name=study_name or info["study"], storage=open_storage(url)), info
