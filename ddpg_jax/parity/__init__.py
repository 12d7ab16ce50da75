"""Parity of the JAX agent with the PyTorch reference, number for number.

- ``compare_updates`` (``parity.updates``): both implementations update on the same slots
  of the same data and are compared after 0, 1 and N updates;
- ``compare_training`` (``parity.training``): a whole training run of each on one stream
  of draws, compared episode by episode;
- ``run_parity`` and the text tables (``parity.report``); the measure of a difference and
  the tolerances (``parity.metrics``).
"""

from ddpg_jax.parity.metrics import (
    DTYPES,
    RELATIVE,
    SLOT_MISMATCH_SHARE,
    TOLERANCES,
    ParityError,
    Row,
    difference,
    flatten_state,
)
from ddpg_jax.parity.report import (
    ParityReport,
    format_report,
    format_training,
    format_updates,
    run_parity,
)
from ddpg_jax.parity.training import (
    Draws,
    ReplayedDraws,
    TrainingParity,
    compare_training,
    recording_step,
    run_jax_recorded,
)
from ddpg_jax.parity.updates import (
    UpdateParity,
    collect_transitions,
    compare_updates,
    describe_replay,
    prime_torch_priorities,
)

__all__ = [
    "DTYPES", "RELATIVE", "SLOT_MISMATCH_SHARE", "TOLERANCES", "Draws", "ParityError",
    "ParityReport", "ReplayedDraws", "Row", "TrainingParity", "UpdateParity",
    "collect_transitions", "compare_training", "compare_updates", "describe_replay",
    "difference", "flatten_state", "format_report", "format_training", "format_updates",
    "prime_torch_priorities", "recording_step", "run_jax_recorded", "run_parity",
]
