"""The segments of an on-device batch, chunk by chunk: each segment advances every chunk
(``batch_loop.BatchLoop``) in turn, so that all runs of the batch stand at the same step
between segments, where they evaluate, checkpoint, report progress and may be stopped;
``--resume`` then continues every chunk from that step."""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import Any

import jax
import numpy as np

from ddpg_jax.console import Progress, StopSignals
from ddpg_jax.errors import TrainingDiverged, TrainingInterrupted
from ddpg_jax.ondevice.batch_loop import BatchLoop
from ddpg_jax.ondevice.scan import segments
from ddpg_jax.run.health import ADVICE


def _live(chunks: list[BatchLoop]) -> list[BatchLoop]:
    return [c for c in chunks if c.live()]


def _last_saved(chunks: list[BatchLoop]) -> Path | None:
    first = _live(chunks)[0]
    return first.last_saved[first.live()[0]]


def diverged_text(chunks: list[BatchLoop]) -> str:
    """The batch's diverged runs, each with where and why, and how many went on."""
    texts = [c.diverged[i] for c in chunks for i in sorted(c.diverged)]
    others = sum(len(c.live()) for c in chunks)
    went_on = f"; the batch's other {others} runs trained to the end" if others else ""
    return f"{'; '.join(texts)}{went_on} (each diverged run says where in its diverged.json; {ADVICE})"


def _write_evals(chunks: list[BatchLoop], step: int, evals: list[Any], bar: Progress, quiet: bool) -> None:
    means = [m for c, ev in zip(chunks, evals, strict=True) for m in c.write_eval(step, ev)]
    mean = float(np.mean(means))
    bar.update(step, ev=mean)
    if not quiet:
        bar.log(f"step {step:>7d}  eval return, mean of {len(means)} runs {mean:8.1f}")


def _final_evals(chunks: list[BatchLoop], base, bar: Progress, quiet: bool) -> None:
    """Resumed after the last checkpoint: the final evaluation it dropped."""
    live = _live(chunks)
    evals = live[0].counters[live[0].live()[0]].evals
    if not evals or evals[-1]["step"] != base.total_steps:
        _write_evals(live, base.total_steps, [c.shared.evaluate_all(c.policies()) for c in live],
                     bar, quiet)


def train_chunks(chunks: list[BatchLoop], bar: Progress, resume: bool, quiet: bool,
                 on_segment, root: Path) -> list[dict[str, Any]]:
    """Trains the started chunks to ``total_steps``: the records, checkpoints and final
    outputs of every run, in the chunks' order.

    Raises:
      TrainingInterrupted: SIGINT/SIGTERM, after the segment's checkpoints.
      TrainingDiverged: runs went non-finite (once the others have finished).
    """
    base, step = chunks[0].base, chunks[0].step
    hosts: list[Any] = [None] * len(chunks)
    with contextlib.ExitStack() as stack:
        for c in chunks:
            c.open_logs(stack, bar)
        signals = stack.enter_context(StopSignals())
        stack.callback(bar.stop)
        if resume and not quiet:
            bar.log(f"resuming {sum(len(c.names) for c in chunks)} runs in {root} from step {step}")
        if not resume and base.eval_every:
            _write_evals(chunks, 0, [c.shared.evaluate_all(c.policies()) for c in chunks], bar, quiet)
        saved_at = step
        for end, length, do_eval in segments(base, step):
            live = _live(chunks)
            if not live:
                break
            done = [(k, *c.run_segment(end, length, do_eval)) for k, c in enumerate(chunks) if c.live()]
            returns = np.concatenate([out.episode_return[out.done] for _, _, _, out in done])
            for k, host, _, _ in done:
                hosts[k] = host
            if on_segment is not None:
                on_segment(end)
            bar.update(end, rate=chunks[0].shared.rate() or 0.0,
                       ret=float(np.mean(returns)) if returns.size else float("nan"))
            live = _live(chunks)
            if not live:
                break
            last = end == base.total_steps
            on_grid = bool(base.eval_every) and end % base.eval_every == 0
            evals = [ev for k, _, ev, _ in done if chunks[k].live()]
            if do_eval and on_grid:
                _write_evals(live, end, evals, bar, quiet)
            due = base.checkpoint_every and end // base.checkpoint_every > saved_at // base.checkpoint_every
            if due or last or signals.signum:
                for c in live:
                    c.save(hosts[chunks.index(c)], end)
                saved_at = end
            if signals.signum and not last:
                raise TrainingInterrupted(signals.signum, end, _last_saved(chunks), root)
            if last and not on_grid:  # after the checkpoint: a resume to more steps drops it
                _write_evals(live, end, evals, bar, quiet)
        if not _live(chunks):
            raise TrainingDiverged(diverged_text(chunks))
        _final_evals(chunks, base, bar, quiet)
        if signals.signum:  # in the last segment: stop before the outputs, as the host loop
            raise TrainingInterrupted(signals.signum, chunks[0].step, _last_saved(chunks), root)
    results = [r for k, c in enumerate(chunks) if c.live()
               for r in c.finish(hosts[k] if hosts[k] is not None else jax.tree.map(np.array, c.carry))]
    if any(c.diverged for c in chunks):
        raise TrainingDiverged(diverged_text(chunks))
    return results
