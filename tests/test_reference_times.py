"""The shipped expert times are the expert's, and a cold solve in several processes equals the serial one."""

import numpy as np
import pandas as pd
import pytest

from evaluate import references
from evaluate.references import _solve_rows, expert_tf
from evaluate.suites import box_starts
from quad2d_env import Quad2DConfig

BOX_N = 1000  # evaluate.leaderboard.BOX_N, seed 0: the starts the tables were solved for


@pytest.mark.slow
@pytest.mark.parametrize("eps", [0.2, 0.5])
def test_the_shipped_times_are_the_experts_on_the_leaderboards_box(eps):
    config = Quad2DConfig()
    starts = box_starts(config, BOX_N, 0)
    shipped = expert_tf(starts, eps, cache=None, progress=False, config=config)
    assert len(shipped) == BOX_N and shipped.notna().all().all()
    picks = np.random.default_rng(7).choice(BOX_N, 6, replace=False)
    fresh = pd.DataFrame(_solve_rows(starts[picks], eps, config))
    np.testing.assert_allclose(fresh.to_numpy(float), shipped.iloc[picks].to_numpy(float), rtol=1e-6, atol=1e-6)


def test_the_shipped_times_are_package_data_named_as_the_cache():
    from importlib import resources

    folder = resources.files("evaluate").joinpath(references.SHIPPED)
    names = sorted(p.name for p in folder.iterdir() if p.name.startswith("expert_tf") and p.name.endswith(".csv"))
    starts = box_starts(Quad2DConfig(), BOX_N, 0)
    key = references._key(starts, Quad2DConfig())
    assert names == [f"expert_tf_eps{eps:g}_n{BOX_N}_{key:x}.csv" for eps in (0.2, 0.5)]


@pytest.mark.slow
def test_a_shipped_table_that_disagrees_with_the_expert_is_solved_again(tmp_path, monkeypatch):
    config = Quad2DConfig()
    starts = box_starts(config, 3, 5)
    name = f"expert_tf_eps0.2_n3_{references._key(starts, config):x}.csv"
    pd.DataFrame({"tf": [1.0, 2.0, 3.0], "arrival": [1.0, 2.0, 3.0]}).to_csv(tmp_path / name, index=False)
    monkeypatch.setattr(references, "SHIPPED", str(tmp_path))
    with pytest.warns(UserWarning, match="do not match the expert"):
        table = expert_tf(starts, 0.2, cache=None, progress=False, config=config)
    np.testing.assert_allclose(table.to_numpy(float), pd.DataFrame(_solve_rows(starts, 0.2, config)).to_numpy(float))


@pytest.mark.slow
def test_a_cold_solve_in_two_processes_equals_the_serial_one(tmp_path):
    starts = box_starts(Quad2DConfig(), 4, 11)
    serial = expert_tf(starts, 0.5, cache=None, progress=False)
    parallel = expert_tf(starts, 0.5, cache=tmp_path, progress=False, workers=2)
    pd.testing.assert_frame_equal(serial, parallel)
    assert len(list(tmp_path.glob("expert_tf_eps0.5_n4_*.csv"))) == 1
