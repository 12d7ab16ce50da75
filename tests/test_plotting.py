import json

import numpy as np

from ddpg_jax.plotting import default_plot_path, figure_title, moving_average


def test_moving_average_is_trailing_and_shorter_at_the_start():
    assert np.allclose(moving_average([1, 2, 3, 4], 2), [1, 1.5, 2.5, 3.5])
    assert moving_average([], 3).size == 0


def test_title_names_the_environments_and_default_path(tmp_path):
    for name, env_id in (("a", "Pendulum-v1"), ("b", "Pendulum-v1"), ("c", "MountainCarContinuous-v0")):
        (tmp_path / name).mkdir()
        (tmp_path / name / "config.json").write_text(json.dumps({"env_id": env_id}))
    runs = [tmp_path / n for n in "abc"]
    assert figure_title(runs[:1]) == "DDPG on Pendulum-v1 (1 run)"
    assert figure_title(runs) == "DDPG on Pendulum-v1, MountainCarContinuous-v0 (3 runs)"
    assert figure_title([tmp_path / "missing"]) == "DDPG on unknown environment (1 run)"
    assert default_plot_path(runs[:1]) == tmp_path / "a.png"  # beside the run: plot only reads it
    assert default_plot_path(runs) == tmp_path / "plot.png"
