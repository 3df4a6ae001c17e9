"""The shipped expert times are the expert's, and a cold solve in several processes equals the serial one."""

import numpy as np
import pandas as pd
import pytest

from evaluate import expert_cache
from evaluate.expert_cache import SPOT_RTOL
from evaluate.references import BOX_TABLE_PREFIX, _solve_rows, expert_tf, start_keys
from evaluate.suites import box_starts
from quad2d_env import Quad2DConfig

BOX_N = 1000  # evaluate.leaderboard.BOX_N, seed 0: the starts the tables were solved for


@pytest.mark.slow
@pytest.mark.parametrize("eps", [0.2, 0.5])
def test_the_shipped_times_are_the_experts_on_the_leaderboards_box(eps):
    config = Quad2DConfig()
    starts = box_starts(config, BOX_N, 0)
    shipped = expert_tf(starts, eps, cache=None, progress=False, config=config)
    assert len(shipped) == BOX_N and shipped[["tf", "arrival"]].notna().all().all()
    assert shipped["source"].str.startswith(f"shipped {BOX_TABLE_PREFIX}eps{eps:g}_box{BOX_N}_seed0.csv").all()
    picks = np.random.default_rng(7).choice(BOX_N, 6, replace=False)
    fresh = pd.DataFrame(_solve_rows(starts[picks], eps, config))
    shipped_rows = shipped.iloc[picks][["tf", "arrival"]].to_numpy(float)
    np.testing.assert_allclose(fresh.to_numpy(float), shipped_rows, rtol=SPOT_RTOL, atol=SPOT_RTOL)


@pytest.mark.parametrize("eps", [0.2, 0.5])
def test_the_shipped_times_hold_the_leaderboards_box_starts_keyed_as_the_cache(eps):
    shipped = expert_cache.read_shipped(f"{BOX_TABLE_PREFIX}eps{eps:g}_box{BOX_N}_seed0.csv")
    assert shipped is not None, "the shipped table is missing or fails its content hash"
    frame, _ = shipped
    assert list(frame.index) == start_keys(box_starts(Quad2DConfig(), BOX_N, 0), eps, Quad2DConfig())


def test_the_shipped_box_times_are_the_only_box_tables_in_the_package():
    assert expert_cache.shipped_names(BOX_TABLE_PREFIX) == [
        f"{BOX_TABLE_PREFIX}eps{eps:g}_box{BOX_N}_seed0.csv" for eps in (0.2, 0.5)
    ]


@pytest.mark.slow
def test_a_cold_solve_in_two_processes_equals_the_serial_one(tmp_path):
    starts = box_starts(Quad2DConfig(), 4, 11)
    serial = expert_tf(starts, 0.5, cache=None, progress=False)
    parallel = expert_tf(starts, 0.5, cache=tmp_path, progress=False, workers=2)
    pd.testing.assert_frame_equal(serial, parallel)
    assert len(list((tmp_path / "expert_tf").glob("*.json"))) == 4
