"""train.refine: closed-loop refinement through the differentiable twin, on problems small enough for seconds.

Every run here refines the shipped flagship (policies/models/gcnet_eps0.2) on a few short flights
and validates on a few kernel flights at one delay, without the expert (``val_expert=False``).
"""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from policies.export import load_network, write_c, write_onnx
from policies.export_c import CPolicy
from policies.gcnet import GCNetPolicy, load_gcnet
from quad2d_env.config import Quad2DConfig
from quad2d_env.twin import Twin
from train.refine import RefineConfig, lead_in, main, network_act, refine, train_iteration
from train.refine_flights import Cost, LeadIn, draw_drones, fly_window

FLAGSHIP = Path(__file__).resolve().parents[1] / "policies" / "models" / "gcnet_eps0.2"
TINY = RefineConfig(
    iterations=4,
    batch=8,
    horizon=0.4,
    hold_time=0.2,
    lr=1e-4,
    delay_range=(0.0, 0.048),
    lag_range=(0.0, 0.02),
    mass_range=(0.97, 1.03),
    thrust_range=(0.97, 1.03),
    box_scale=0.3,
    val_every=2,
    val_n=3,
    val_delays=(0.018,),
    val_expert=False,
)
TINY_ARGS = [
    *("--iterations", "2", "--batch", "8", "--horizon", "0.4", "--hold-time", "0.2", "--box-scale", "0.3"),
    *("--val-every", "1", "--val-n", "3", "--val-delays", "0.018", "--no-val-expert", "--no-progress"),
]


@pytest.fixture(autouse=True)
def one_torch_thread():
    """One torch thread, as refine() sets it (on a shared machine a second one only waits), then restored."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def _weights(model: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in model.state_dict().items()}


def _objective_on_fixed_flights(model: torch.nn.Module, config: RefineConfig, n: int = 32) -> float:
    """The objective of ``n`` flights that no training iteration draws (their own seed), without gradients."""
    env = Quad2DConfig()
    rng = np.random.default_rng(12345)
    ranges = (config.delay_range, config.lag_range, config.mass_range, config.thrust_range)
    twin = Twin(env, n, *draw_drones(env, n, rng, *ranges))
    cost = Cost.of(env, config.eps, config.horizon, config.hold_time, config.hold_weight, config.arrive_scale)
    flights = lead_in(model, env, dataclasses.replace(config, batch=n), rng)
    starts, motors, pending, _, _ = flights.windows(rng, n, cost.steps - cost.hold_steps, twin.periods)
    with torch.no_grad():
        terms = fly_window(model, twin, twin.reset(starts, np.zeros((n, 2)), motors, pending), cost, backward=False)
    return float(terms.sum())


def test_refinement_lowers_the_objective_on_flights_it_did_not_train_on() -> None:
    config = dataclasses.replace(TINY, batch=16, horizon=0.5, lr=3e-4)
    env, rng = Quad2DConfig(), np.random.default_rng(0)
    model = load_gcnet(FLAGSHIP)
    # The flagship a little off its fit (2 % noise on every weight, as a shorter fit would leave it):
    # the shipped network is already near this tiny objective's optimum, so six steps show nothing there.
    g = torch.Generator().manual_seed(0)
    with torch.no_grad():
        for p in model.parameters():
            p.add_(0.02 * p.abs().mean() * torch.randn(p.shape, generator=g, dtype=p.dtype))
    before = _objective_on_fixed_flights(model, config)
    opt = torch.optim.Adam(model.parameters(), lr=config.lr)
    cost = Cost.of(env, config.eps, config.horizon, config.hold_time, config.hold_weight, config.arrive_scale)
    flights = lead_in(model, env, config, rng)
    for _ in range(6):
        train_iteration(model, opt, env, config, cost, rng, flights)
    assert _objective_on_fixed_flights(model, config) < 0.9 * before


def test_refinement_is_deterministic_for_a_seed() -> None:
    first, log1 = refine(load_gcnet(FLAGSHIP), TINY, progress=False)
    second, log2 = refine(load_gcnet(FLAGSHIP), TINY, progress=False)
    a, b = _weights(first), _weights(second)
    assert all(torch.equal(a[k], b[k]) for k in a)
    pd.testing.assert_frame_equal(log1.drop(columns="seconds"), log2.drop(columns="seconds"))


def test_a_refinement_killed_after_a_checkpoint_resumes_to_the_uninterrupted_weights(tmp_path: Path) -> None:
    whole, _ = refine(load_gcnet(FLAGSHIP), TINY, progress=False)

    def kill(log: pd.DataFrame) -> None:
        raise KeyboardInterrupt  # as a killed run: the checkpoint is on disk, nothing after it

    checkpoint = tmp_path / "run.checkpoint.pt"
    with pytest.raises(KeyboardInterrupt):
        refine(load_gcnet(FLAGSHIP), TINY, checkpoint=checkpoint, progress=False, on_checkpoint=kill)
    assert torch.load(checkpoint, weights_only=False)["iteration"] == TINY.val_every
    resumed, log = refine(load_gcnet(FLAGSHIP), TINY, checkpoint=checkpoint, progress=False)
    a, b = _weights(whole), _weights(resumed)
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert log["iteration"].tolist() == [0, 2, 4]


def test_a_rerun_with_other_settings_is_refused_naming_each(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "refined"

    def kill(log: pd.DataFrame) -> None:
        raise KeyboardInterrupt

    config = dataclasses.replace(TINY, iterations=2, val_every=1)
    with pytest.raises(KeyboardInterrupt):
        refine(
            load_gcnet(FLAGSHIP),
            config,
            checkpoint=out.with_name("refined.checkpoint.pt"),
            progress=False,
            on_checkpoint=kill,
        )
    with pytest.raises(SystemExit) as exit_:
        main(["--init", str(FLAGSHIP), "--out", str(out), "--lr", "0.001", *TINY_ARGS])
    assert exit_.value.code == 2
    message = capsys.readouterr().err
    for name in ("lr was", "lag_range was", "init was", "--restart"):
        assert name in message


def test_truncated_backpropagation_changes_the_gradient_and_not_the_objective() -> None:
    env = Quad2DConfig()
    rng = np.random.default_rng(0)
    twin = Twin(env, 8, delays=rng.integers(0, 25, 8) * env.physics_dt)
    cost = Cost.of(env, 0.2, 0.3, 0.1, 1.0, 1.0)
    start = twin.reset(rng.uniform(-0.5, 0.5, (8, 6)), np.zeros((8, 2)))
    found = {}
    for segment in (0, cost.steps, 7):
        model = load_gcnet(FLAGSHIP)
        terms = fly_window(model, twin, start, cost, segment)
        found[segment] = (terms.sum(), torch.cat([p.grad.ravel() for p in model.parameters()]))
    assert found[cost.steps][0] == found[0][0] and torch.equal(found[cost.steps][1], found[0][1])
    assert found[7][0] == pytest.approx(found[0][0], rel=1e-12)
    assert not torch.allclose(found[7][1], found[0][1])


def test_training_flights_start_before_their_arrival_with_the_commands_issued_there() -> None:
    env = Quad2DConfig()
    rng = np.random.default_rng(0)
    model = load_gcnet(FLAGSHIP)
    flights = LeadIn.fly(network_act(model), env, rng.uniform(-2.0, 2.0, (6, 6)))
    assert (flights.arrival > 0).all()
    states, motors, pending, which, pick = flights.windows(rng, 12, 50, 3)
    arrival = flights.arrival[which]
    assert ((arrival - 50 <= pick) & (pick <= arrival)).all() and sorted(which[:6]) == list(range(6))
    assert np.array_equal(states, flights.track[which, pick])
    for i in range(12):
        issued = [
            flights.issued[which[i], pick[i] - 1 - j] if pick[i] - 1 - j >= 0 else [env.reset_throttle] * 2
            for j in range(3)
        ]
        assert np.array_equal(pending[i], np.array(issued)) and np.array_equal(motors[i], pending[i, 0])


def test_arrival_term_sums_to_about_the_time_spent_away_from_the_target() -> None:
    env = Quad2DConfig()
    cost = Cost.of(env, 0.0, 1.0, 0.5, 0.0, 1.0)
    twin = Twin(env, 2)
    s = twin.reset(np.array([[3.0, 0, 0, 0, 0, 0], [0.0, 0, 0, 0, 0, 0]]), np.zeros((2, 2)))
    time, _, _ = cost.terms(s, torch.zeros(2, dtype=torch.float64), 0)
    assert time[0] == pytest.approx(env.dt, rel=2e-3) and time[1] == 0.0


def test_a_sharper_arrival_term_is_nearer_the_first_arrival_indicator() -> None:
    env = Quad2DConfig()
    twin = Twin(env, 3)
    # Half the arrival radius inside, on the edge, twice the radius outside (at rest).
    r = env.arrival_radius
    s = twin.reset(np.array([[0.5 * r, 0, 0, 0, 0, 0], [r, 0, 0, 0, 0, 0], [2 * r, 0, 0, 0, 0, 0]]), np.zeros((3, 2)))
    soft, sharp = (Cost.of(env, 0.0, 1.0, 0.5, 0.0, 1.0, p).terms(s, torch.zeros(3), 0)[0] / env.dt for p in (2, 8))
    assert sharp[0] < 0.01 < soft[0] and sharp[1] == pytest.approx(soft[1]) == pytest.approx(0.5)
    assert sharp[2] > 0.99 > soft[2]


def test_a_refined_network_exports_to_c_and_onnx_and_flies_as_numpy(tmp_path: Path) -> None:
    import onnxruntime

    out = tmp_path / "refined"
    main(["--init", str(FLAGSHIP), "--out", str(out), *TINY_ARGS])
    policy = GCNetPolicy.load(out)
    assert policy.config.metadata["refine"]["batch"] == 8 and policy.eps == 0.2
    assert pd.read_csv(out.with_name("refined.progress.csv"))["iteration"].tolist() == [0, 1, 2]
    network = load_network(out)
    states = np.random.default_rng(0).uniform(-3.0, 3.0, (500, 6))
    reference = policy.act(states)
    c_policy = CPolicy(network, build_dir=tmp_path / "c")
    write_c(network, tmp_path / "c_src")
    onnx = write_onnx(network, tmp_path / "refined.onnx")
    session = onnxruntime.InferenceSession(str(onnx))
    (u_onnx,) = session.run(None, {session.get_inputs()[0].name: states.astype(np.float32)})
    assert np.abs(c_policy.act(states) - reference).max() < 1e-4
    assert np.abs(u_onnx - reference).max() < 1e-4


@pytest.mark.slow
def test_a_recipe_refine_stage_runs_train_refine_then_is_skipped_as_done(tmp_path: Path) -> None:
    from policies.gcnet import model_files
    from train.recipe import run_recipe

    (tmp_path / "init").mkdir()
    for path in model_files(FLAGSHIP):
        shutil.copyfile(path, tmp_path / "init" / path.name)
    args = ["--init", "init/gcnet_eps0.2", "--out", "out/refined", *TINY_ARGS]
    recipe = tmp_path / "refine.toml"
    recipe.write_text(f'name = "refined"\n[[stage]]\nkind = "refine"\nargs = {json.dumps(args)}\n')
    assert run_recipe(recipe, tmp_path, log=lambda *_: None) == ["stage 1 (refine): ran"]
    assert (tmp_path / "out" / "refined.safetensors").is_file()
    assert run_recipe(recipe, tmp_path, log=lambda *_: None) == ["stage 1 (refine): done already, skipped"]
