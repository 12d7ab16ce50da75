"""How a batch of runs is cut into the chunks that each loop advances in one call. It
imports nothing of the package.

A batch of many runs is not trained as one vmapped call: past a few runs, their
parameters, Adam moments and sampled batches leave the CPU's cache and each run gets
slower, and a call whose runs do not divide among the host devices cannot be sharded
over them (``ondevice.scan.runs_sharding``). So a batch is cut into consecutive chunks of
at most ``MAX_RUNS`` runs, sized to shard (docs/benchmarks.md, "Chunks and host
devices", has the measurement). A run's float32 rounding depends on the runs of its
chunk, so the chunks are a batch's record (``ondevice.json``, ``batch.json``).
"""

from __future__ import annotations

MAX_RUNS = 8  # runs per chunk on a CPU


def chunks(n_runs: int, devices: int = 1, max_runs: int = MAX_RUNS) -> list[slice]:
    """The chunks of a batch of ``n_runs`` runs, as consecutive slices of it.

    The rule: every chunk but at most one has a size that is a multiple of ``devices``
    (so it shards over them) and at most ``max_runs`` (rounded down to a multiple of
    ``devices``, and at least ``devices``); those chunks are as few as that allows and as
    even as multiples of ``devices`` can be, the larger first. The ``n_runs % devices``
    runs that cannot shard come last, as one small chunk. So with two devices 32 runs are
    8, 8, 8, 8; 21 are 8, 6, 6, 1; 12 are 6, 6; and with one device 21 are 7, 7, 7.

    Args:
      n_runs: the batch's runs (>= 1).
      devices: the devices a chunk's runs axis is sharded over (>= 1).
      max_runs: the most runs of one chunk (>= 1).

    Returns:
      Slices ``[start, stop)`` that cover ``range(n_runs)`` in order.

    Raises:
      ValueError: an argument below 1.
    """
    for name, value in (("n_runs", n_runs), ("devices", devices), ("max_runs", max_runs)):
        if not isinstance(value, int) or isinstance(value, bool) or value < 1:
            raise ValueError(f"{name}={value!r} is invalid; allowed: an integer >= 1")
    size = max(devices, max_runs - max_runs % devices)  # the largest chunk
    shardable, rest = n_runs - n_runs % devices, n_runs % devices
    units = shardable // devices  # in multiples of devices
    count = -(-shardable // size)  # ceil
    sizes = [devices * (units // count + (i < units % count)) for i in range(count)] if count else []
    if rest:
        sizes.append(rest)
    out, start = [], 0
    for n in sizes:
        out.append(slice(start, start + n))
        start += n
    return out


def resumed_groups(names: list[str], recorded: object) -> list[list[int]]:
    """A resumed batch's chunks as lists of indices into ``names``: the chunks ``recorded``
    (lists of run names, as a batch's manifest keeps them) less the runs not in
    ``names``, where they cover ``names`` exactly; otherwise (a batch written before
    chunking, or an unreadable record) the whole batch as one chunk."""
    index = {name: i for i, name in enumerate(names)}
    whole = [list(range(len(names)))]
    if not isinstance(recorded, list) or not all(isinstance(g, list) for g in recorded):
        return whole
    groups = [[index[n] for n in group if isinstance(n, str) and n in index] for group in recorded]
    groups = [g for g in groups if g]
    return groups if sorted(i for g in groups for i in g) == whole[0] else whole

