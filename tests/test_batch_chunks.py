"""How a batch is cut into chunks: consecutive, covering, at most ``max_runs`` each, and
every chunk but one small last one shards over the devices."""

import pytest
from hypothesis import given
from hypothesis import strategies as st

from ddpg_jax.batch_chunks import MAX_RUNS, chunks, resumed_groups


def _sizes(*args, **kw):
    return [s.stop - s.start for s in chunks(*args, **kw)]


@pytest.mark.parametrize(("n", "devices", "sizes"), [
    (32, 2, [8, 8, 8, 8]), (21, 2, [8, 6, 6, 1]), (33, 2, [8, 8, 8, 8, 1]), (12, 2, [6, 6]),
    (9, 2, [8, 1]), (8, 2, [8]), (3, 2, [2, 1]), (1, 2, [1]), (21, 1, [7, 7, 7]),
    (33, 1, [7, 7, 7, 6, 6]), (8, 1, [8]), (40, 16, [16, 16, 8]),
])
def test_worked_sizes(n, devices, sizes):
    assert _sizes(n, devices) == sizes


@given(st.integers(1, 200), st.integers(1, 16), st.integers(1, 40))
def test_chunks_cover_in_order_and_shard(n, devices, max_runs):
    found = chunks(n, devices, max_runs)
    assert [s.start for s in found] == [0] + [s.stop for s in found[:-1]] and found[-1].stop == n
    sizes = [s.stop - s.start for s in found]
    largest = max(devices, max_runs - max_runs % devices)
    assert all(0 < k <= largest for k in sizes)
    odd = [k for k in sizes if k % devices]
    assert odd == ([n % devices] if n % devices else [])  # one small chunk, last
    if odd:
        assert sizes[-1] == odd[0]
    even = [k for k in sizes if k % devices == 0]
    assert len(even) == -(-(n - n % devices) // largest)  # as few as the size allows
    assert not even or max(even) - min(even) <= devices  # and as even


def test_default_and_bad_arguments():
    assert MAX_RUNS == 8 and _sizes(16) == [8, 8]
    for bad in ({"n_runs": 0}, {"n_runs": 3, "devices": 0}, {"n_runs": 3, "max_runs": 0},
                {"n_runs": 2.0}, {"n_runs": True}):
        with pytest.raises(ValueError, match=r"=.* is invalid; allowed: an integer >= 1"):
            chunks(**bad)


def test_a_resumed_batch_keeps_its_recorded_chunks_less_the_runs_left_out():
    names = ["a", "b", "c", "d"]
    assert resumed_groups(names, [["a", "b"], ["c", "d"]]) == [[0, 1], [2, 3]]
    # A run left out (it diverged) leaves its chunk; a chunk left empty goes.
    assert resumed_groups(["a", "c", "d"], [["a", "b"], ["c", "d"]]) == [[0], [1, 2]]
    assert resumed_groups(["c", "d"], [["a", "b"], ["c", "d"]]) == [[0, 1]]
    # No record (a batch written before chunking), a broken one, or one that misses a run:
    # the whole batch is one chunk.
    for recorded in (None, "ab", [], [["a", "b"]], [["a", "b"], [3]]):
        assert resumed_groups(names, recorded) == [[0, 1, 2, 3]], recorded
