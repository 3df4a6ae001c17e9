"""``--policies`` and ``--hold`` apply to the leaderboard's course suite."""

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from evaluate.leaderboard import main
from quad2d_env import Quad2DConfig

CHOSEN = "G&CNet(eps=0.2), gate to gate"
HOLD = 0.5


@pytest.fixture(scope="module")
def flown(tmp_path_factory) -> Path:
    """The folder of a course suite of the named courses, one controller named, held HOLD s."""
    out = tmp_path_factory.mktemp("courses")
    main(["--suites", "course", "--course-n", "0", "--policies", CHOSEN, "--hold", str(HOLD), "--out", str(out)])
    return out


@pytest.mark.slow
def test_the_course_suite_flies_only_the_controllers_that_policies_names(flown):
    assert set(pd.read_csv(flown / "course.csv").policy) == {CHOSEN}
    assert set(pd.read_csv(flown / "course_summary.csv").policy) == {CHOSEN}


@pytest.mark.slow
def test_the_course_suite_holds_the_final_stop_for_the_hold_given(flown):
    done = pd.read_csv(flown / "course.csv").query("completed")
    held = (done.end_time - done.course_time).to_numpy()  # from the first arrival to the end of the hold
    assert len(held) > 0 and held.min() == pytest.approx(HOLD, abs=Quad2DConfig().dt + 1e-9)
    assert np.all(held >= HOLD - 1e-9)  # a drone that leaves the stop starts the hold again
