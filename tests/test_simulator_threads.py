"""The kernel's own thread pool and its environment entry points (step_env, advance, place)."""

import os
import subprocess
import sys

import numpy as np
import pytest

from quad2d_env import Simulator, _sim, make_config
from quad2d_env.episode import Episodes

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _fly(n, threads, steps=30, **overrides):
    cfg = make_config(**overrides)
    sim = Simulator(cfg, n)
    sim.max_threads = threads
    rng = np.random.default_rng(1)
    box = np.asarray(cfg.initial_box)
    sim.reset(slice(None), rng.uniform(box[:, 0], box[:, 1], (n, 6)), rng.uniform(-1, 1, (n, 2)))
    out = []
    for _ in range(steps):
        sim.step(cfg.hover_throttle + rng.uniform(-0.3, 0.3, (n, 2)))
        out.append(np.concatenate([sim._state.ravel(), sim.reward, sim.flags, sim.obs.ravel()]))
    return np.array(out), sim.ndone


@pytest.mark.parametrize("overrides", [{}, {"delay": 0.018, "motor_time_constant": 0.02}])
def test_results_do_not_depend_on_the_thread_count(overrides):
    n = _sim.PAR_MIN + 3 * _sim.BLOCK + 17  # threads used, a partial last block
    one, done1 = _fly(n, 1, **overrides)
    for threads in (2, 3, 0):
        many, done = _fly(n, threads, **overrides)
        np.testing.assert_array_equal(one, many)
        assert done == done1


def test_the_default_uses_threads_only_above_par_min(monkeypatch):
    monkeypatch.delenv("QUAD2D_NUM_THREADS", raising=False)
    assert Simulator(make_config(), 4).max_threads == 0  # 0: every core, for batches >= PAR_MIN
    monkeypatch.setenv("QUAD2D_NUM_THREADS", "1")
    assert Simulator(make_config(), 4).max_threads == 1
    monkeypatch.setenv("QUAD2D_NUM_THREADS", "-1")
    with pytest.raises(ValueError, match="QUAD2D_NUM_THREADS"):
        Simulator(make_config(), 4)


def test_a_forked_child_steps_with_threads_of_its_own():
    """The pool's workers do not survive fork: the child starts its own."""
    code = (
        "import os, numpy as np\n"
        "from quad2d_env import Simulator, _sim, make_config\n"
        "n = _sim.PAR_MIN * 2\n"
        "sim = Simulator(make_config(), n); sim.max_threads = 2\n"
        "sim.reset(slice(None), np.zeros((n, 6)), np.zeros((n, 2)))\n"
        "a = np.full((n, 2), 0.5); sim.step(a)\n"
        "pid = os.fork()\n"
        "if pid == 0:\n"
        "    sim.step(a); os._exit(0 if np.isfinite(sim.obs).all() else 3)\n"
        "_, status = os.waitpid(pid, 0)\n"
        "raise SystemExit(os.waitstatus_to_exitcode(status))\n"
    )
    subprocess.run([sys.executable, "-c", code], cwd=ROOT, check=True, timeout=60)


def test_step_env_reports_drone_zero_as_the_single_env_does():
    cfg = make_config(arrival_radius=0.5, arrival_speed=0.5, hold_time=0.02)
    sim = Simulator(cfg, 1)
    sim.reset(slice(None), np.zeros((1, 6)), np.zeros((1, 2)))
    hover = np.full(2, cfg.hover_throttle)
    reward, terminated, truncated, arrived, failed, held, t, arrival_time, hold = sim._kernel.step_env(hover)
    assert (terminated, truncated, arrived, failed, held) == (False, False, True, False, False)
    assert reward == sim.reward[0] and t == 1 * cfg.dt and arrival_time == 1 * cfg.dt and hold == 0.0
    sim.reset(slice(None), np.array([[0.0, 0.0, 0.0, -3.0, 0.0, 0.0]]), np.zeros((1, 2)))
    assert sim._kernel.step_env(hover)[7] is None  # not arrived yet: None, as info["arrival_time"]


@pytest.mark.parametrize("action", [np.zeros((2, 1)), np.zeros(4)[::2], np.zeros(2, dtype=np.int64), [0.5, 0.5]])
def test_the_strict_entry_points_refuse_other_shapes_with_typeerror(action):
    sim = Simulator(make_config(), 1)
    for step in (sim._kernel.step_env, sim._kernel.advance):
        with pytest.raises(TypeError):
            step(action)


def test_place_refuses_non_finite_values_and_changes_nothing():
    sim = Simulator(make_config(delay=0.01), 3)
    sim.reset(slice(None), np.ones((3, 6)), np.zeros((3, 2)))
    before = (sim._state.copy(), sim._target.copy(), sim._ring.copy(), sim.obs.copy())
    bad = np.ones((3, 6))
    bad[2, 4] = np.nan
    with pytest.raises(ValueError, match="finite"):
        sim.reset(slice(None), bad, np.zeros((3, 2)))
    with pytest.raises(IndexError):
        sim._kernel.place(np.array([3]), np.zeros((1, 6)), np.zeros((1, 2)), 0.5)
    for a, b in zip(before, (sim._state, sim._target, sim._ring, sim.obs)):
        np.testing.assert_array_equal(a, b)


def test_episodes_step_converts_lists_and_refuses_wrong_shapes():
    e = Episodes(make_config(), 2, autoreset=True)
    e.seed([0, 1])
    e.reset()
    obs, *_ = e.step([[0.5, 0.5], [0.5, 0.5]])
    assert obs.shape == (2, 6)
    with pytest.raises(ValueError, match="shape"):
        e.step(np.zeros((2, 3)))


def test_the_outcome_blocks_hold_the_named_arrays_and_done_is_terminated_or_truncated():
    cfg = make_config(max_episode_time=0.05, flight_box=(1e3, 1e3), max_pitch=1e3)
    e = Episodes(cfg, 8, autoreset=True)
    e.seed(list(range(8)))
    e.reset()
    sim = e.sim
    for k in range(5):
        obs, reward, terminated, truncated, info = e.step(np.full((8, 2), cfg.hover_throttle))
        np.testing.assert_array_equal(info["done"], terminated | truncated)
        assert info["done"].all() == (k == 4)  # the 5-step limit, nothing earlier
        assert not np.shares_memory(reward, sim.reward) and not np.shares_memory(info["done"], sim.done)
    assert np.shares_memory(sim.reward, sim.outcome_float) and np.shares_memory(sim.held, sim.outcome_bool)


def test_the_workers_sleep_between_steps():
    """No thread spins after a threaded step: the process uses no CPU while the caller sleeps."""
    import time

    n = _sim.PAR_MIN * 2
    sim = Simulator(make_config(), n)
    sim.max_threads = 2
    sim.reset(slice(None), np.zeros((n, 6)), np.zeros((n, 2)))
    for _ in range(5):
        sim.step(np.full((n, 2), 0.5))
    before = time.process_time()
    time.sleep(0.5)
    assert time.process_time() - before < 0.1
