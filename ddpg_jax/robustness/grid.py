"""The grid of a robustness evaluation: its axes, their values, and the cells.

An axis is a condition of ``env_params`` (``obs_noise``, ``action_noise``, ``latency``,
and an environment's physical parameters). ``--grid NAME=V1,V2,...`` given once is a
1-D sweep of that axis, twice the product of the two (a heatmap); with none, the
default sweeps each of ``DEFAULT_SWEEPS``' axes alone, the others nominal. A cell is one
full condition: every axis with a value, the nominal value where the grid gives none.
"""

from __future__ import annotations

from typing import NamedTuple

from ddpg_jax.env_params import axes, check_value

# The default: each axis swept alone (a physical axis only where the environment has it).
DEFAULT_SWEEPS: dict[str, tuple[float, ...]] = {
    "obs_noise": (0.0, 0.05, 0.1, 0.2),
    "latency": (0, 1, 2),
    "action_noise": (0.0, 0.1, 0.3),
    "mass": (0.7, 1.0, 1.3),
    "length": (0.8, 1.0, 1.2),
}
MAX_AXES = 2  # a product of more does not draw as one heatmap
MAX_CELLS = 1_000


class Grid(NamedTuple):
    """``axes``: name -> its values, in order; ``product``: the cells are the product of
    the axes (True) or each axis swept alone (False); ``cells``: one dict per cell, every
    condition of the environment -> its value."""

    axes: dict[str, tuple[float, ...]]
    product: bool
    cells: list[dict[str, float]]


def parse_axis(text: str) -> tuple[str, tuple[float, ...]]:
    """``"obs_noise=0,0.1,0.2"`` -> ``("obs_noise", (0.0, 0.1, 0.2))``.

    Raises:
      ValueError: one line, naming the item and what is allowed.
    """
    name, eq, values = text.partition("=")
    allowed = "allowed: NAME=V1,V2,..., e.g. obs_noise=0,0.1,0.2"
    if not (eq and name and values):
        raise ValueError(f"grid={text!r} is invalid; {allowed}")
    try:
        parsed = tuple(float(v) for v in values.split(","))
    except ValueError:
        raise ValueError(f"grid={text!r} has a value that is not a number; {allowed}") from None
    if len(set(parsed)) < len(parsed):
        raise ValueError(f"grid={text!r} gives a value twice; allowed: distinct values")
    return name.strip(), parsed


def make_grid(env_id: str, specs: list[str] | None = None) -> Grid:
    """The grid of ``--grid`` ``specs`` (None or empty: the default sweeps) on ``env_id``.

    Raises:
      ValueError: an unknown axis, a value out of its bounds (``env_params.check_value``),
        an axis given twice, more than ``MAX_AXES`` axes, or over ``MAX_CELLS`` cells.
    """
    nominal = axes(env_id)
    if not specs:
        chosen = {k: v for k, v in DEFAULT_SWEEPS.items() if k in nominal}
        return Grid(chosen, False, _sweep_cells(nominal, chosen))
    chosen: dict[str, tuple[float, ...]] = {}
    for text in specs:
        name, values = parse_axis(text)
        if name in chosen:
            raise ValueError(f"grid: {name!r} is given twice; allowed: each axis once")
        for value in values:
            check_value(env_id, name, value, "grid")
        chosen[name] = values
    if len(chosen) > MAX_AXES:
        raise ValueError(f"grid: {len(chosen)} axes ({', '.join(chosen)}); allowed: at most "
                         f"{MAX_AXES} (a 1-D sweep or a 2-D heatmap)")
    cells = [dict(nominal)]
    for name, values in chosen.items():
        cells = [{**cell, name: v} for cell in cells for v in values]
    if len(cells) > MAX_CELLS:
        raise ValueError(f"grid: {len(cells)} cells; allowed: at most {MAX_CELLS}")
    return Grid(chosen, True, cells)


def _sweep_cells(nominal: dict[str, float], sweeps: dict[str, tuple[float, ...]]) -> list[dict[str, float]]:
    """Each axis alone; the all-nominal cell once."""
    cells, seen = [], set()
    for name, values in sweeps.items():
        for v in values:
            cell = {**nominal, name: v}
            key = tuple(sorted(cell.items()))
            if key not in seen:
                seen.add(key)
                cells.append(cell)
    return cells


def varied(grid: Grid, cell: dict[str, float]) -> dict[str, float]:
    """The cell's values of the grid's axes (what a table row shows)."""
    return {name: cell[name] for name in grid.axes}
