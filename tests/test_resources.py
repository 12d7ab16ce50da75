"""Memory estimates: the parts by hand, the process counted, and the on-device estimate
an upper bound (within 3x) of the peak RSS that 1 and 8 runs of the default config reach
(measured by ``experiments/bench/memory_peak.py``).
"""

from __future__ import annotations

import importlib.util
from pathlib import Path

import pytest

from ddpg_jax.config import Config
from ddpg_jax.ondevice.batch import check_memory
from ddpg_jax.resources import PROCESS_BYTES, memory_estimate, memory_parts, over_budget

ROOT = Path(__file__).resolve().parents[1]


def test_the_parts_by_hand_for_the_default_config_on_pendulum():
    # Parameters: actor 3-256-256-1 and critic 4-256-256-1, weights and biases.
    params = (3 * 256 + 256 + 256 * 256 + 256 + 256 + 1) + (4 * 256 + 256 + 256 * 256 + 256 + 256 + 1)
    slot = 2 * 3 + 1 + 3  # obs, action, reward, next_obs, terminated, episode_end
    activations = 4 * 12 * 128 * (256 + 256 + 3 + 1)
    host = memory_parts(Config(), 3, 1)
    assert host == {"buffer_size": 4 * 100_000 * slot, "hidden_sizes": 4 * 8 * params,
                    "batch_size": activations}
    # The device loop holds its carry twice more (XLA's copy in a segment, the driver's
    # host copy): the buffer and the parameters, targets and Adam moments.
    device = memory_parts(Config(), 3, 1, 8, on_device=True)
    assert device == {"buffer_size": 8 * 3 * 4 * 100_000 * slot, "hidden_sizes": 8 * 4 * 16 * params,
                      "batch_size": 8 * activations}
    assert memory_estimate(Config(), 3, 1, 8, on_device=True) == PROCESS_BYTES + sum(device.values())


def test_a_pixel_run_counts_its_observations_as_levels():
    """A pixel buffer keeps obs and next_obs as uint8 (``replay.levels``), the rest float32."""
    obs_dim = 84 * 84 * 3
    parts = memory_parts(Config(pixels=True, buffer_size=1000), obs_dim, 1, 4, on_device=True)
    assert parts["buffer_size"] == 4 * 3 * 1000 * (2 * obs_dim + 4 * (1 + 3))


def test_the_process_itself_counts_towards_the_budget():
    parts = memory_parts(Config(), 3, 1)
    available = int(sum(parts.values()) / 0.8) + 2**20  # the runs alone would fit
    found = over_budget(Config(), parts, available)
    assert found is not None and found[0] == "hidden_sizes" and found[2] == PROCESS_BYTES + sum(parts.values())
    assert over_budget(Config(), parts, int((PROCESS_BYTES + sum(parts.values())) / 0.8) + 1) is None
    with pytest.raises(ValueError, match="buffer_size=100000 is invalid for 64 on-device runs"):
        check_memory(Config(), 64, 3, 1, available=int(memory_estimate(Config(), 3, 1, 64) / 0.8))
    check_memory(Config(), 64, 3, 1, available=int(memory_estimate(Config(), 3, 1, 64, on_device=True) / 0.8) + 1)


def _bench():
    spec = importlib.util.spec_from_file_location("memory_peak", ROOT / "experiments/bench/memory_peak.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.mark.slow
@pytest.mark.parametrize("runs", [1, 8])
def test_the_on_device_estimate_bounds_the_peak_rss_of_a_real_batch(tmp_path, runs):
    peak = _bench().peak_rss(runs, 1000, tmp_path / "runs", ["--eval-episodes", "2"])
    estimate = memory_estimate(Config(), 3, 1, runs, on_device=True)
    assert peak <= estimate <= 3 * peak, (runs, peak / 2**20, estimate / 2**20)
