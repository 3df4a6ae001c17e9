"""Batched PPO (python -m train.ppo_batched): tiny runs end to end, deterministic, resumable, loadable, refusing."""

import importlib.util
import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
from safetensors.numpy import load_file

from evaluate.registry import available_policies
from evaluate.suites import flight_test, paper_box
from policies.ppo_batched import BatchedPPOPolicy, load_batched_policy
from policies.rl_runs import load_rl_policy
from train.batched.run import _agent_at, policy_of
from train.batched.settings import PPOSettings
from train.ppo_batched import main

ROOT = Path(__file__).resolve().parents[1]
TINY = ["--envs", "16", "--rollout", "8", "--minibatches", "2", "--epochs", "2", "--checkpoint-every", "512"]
TINY += ["--val-n", "4", "--report-n", "0", "--quiet"]
"""Two checkpoints (512 and 1024 env steps) of 16 drones, 2 delay groups, action repeat 2."""


def _run(out: Path, *extra: str) -> dict:
    return main([*TINY, "--steps", "1024", "--out", str(out), *extra])


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("ppo_batched") / "run"
    _run(out)
    return out


def _weights(out: Path) -> dict[str, np.ndarray]:
    return load_file(str(out / "policy.safetensors"))


def test_two_runs_with_one_seed_end_with_equal_weights(tiny_run, tmp_path):
    _run(tmp_path / "again")
    a, b = _weights(tiny_run), _weights(tmp_path / "again")
    assert a.keys() == b.keys()
    for key in a:
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    last = torch.load(tiny_run / "checkpoints" / "ckpt_1024.pt", weights_only=True)["agent"]
    again = torch.load(tmp_path / "again" / "checkpoints" / "ckpt_1024.pt", weights_only=True)["agent"]
    assert all(torch.equal(last[k], again[k]) for k in last)


def test_another_seed_trains_other_weights(tiny_run, tmp_path):
    _run(tmp_path / "seed1", "--seed", "1")
    assert not np.array_equal(_weights(tiny_run)["layers.0.weight"], _weights(tmp_path / "seed1")["layers.0.weight"])


def test_a_killed_run_resumes_from_its_last_checkpoint_to_the_unkilled_runs_weights(tiny_run, tmp_path):
    out = tmp_path / "killed"
    shutil.copytree(tiny_run, out)
    # Killed after its first checkpoint: the second and everything written at the end never happened.
    for name in ("summary.json", "policy.json", "policy.safetensors", "learning_curve.csv"):
        (out / name).unlink()
    (out / "checkpoints" / "ckpt_1024.pt").unlink()
    state = {"env_steps": 512, "file": "ckpt_512.pt", "wall_s": 0.0}
    (out / "checkpoints" / "state.json").write_text(json.dumps(state))
    _run(out)
    resumed = torch.load(out / "checkpoints" / "ckpt_1024.pt", weights_only=True)
    unkilled = torch.load(tiny_run / "checkpoints" / "ckpt_1024.pt", weights_only=True)
    assert all(torch.equal(resumed["agent"][k], unkilled["agent"][k]) for k in unkilled["agent"])
    assert len(pd.read_csv(out / "learning_curve.csv")) == len(pd.read_csv(tiny_run / "learning_curve.csv"))


def test_the_reloaded_policy_gives_the_actions_of_the_policy_in_memory(tiny_run):
    summary = json.loads((tiny_run / "summary.json").read_text())
    settings = PPOSettings(**{k: tuple(v) if isinstance(v, list) else v for k, v in summary["settings"].items()})
    ckpt = tiny_run / "checkpoints" / f"ckpt_{summary['selected_checkpoint_steps']}.pt"
    agent = _agent_at(ckpt, settings)
    in_memory = policy_of(agent, settings, {})
    reloaded = load_batched_policy(tiny_run)
    obs = np.random.default_rng(0).uniform(-8, 8, (64, 6))
    np.testing.assert_array_equal(reloaded.act(obs), in_memory.act(obs))
    np.testing.assert_array_equal(reloaded.act(obs[3]), in_memory.act(obs[3]))
    with torch.no_grad():  # and both are the torch actor's deterministic action, sigmoid(mean)
        torch_u = torch.sigmoid(agent.actor(agent.normalise(torch.from_numpy(obs).float()))).numpy()
    np.testing.assert_allclose(reloaded.act(obs), torch_u, atol=1e-5)


def test_a_batched_run_loads_through_load_rl_policy_with_the_eps_it_was_trained_on(tiny_run):
    policy = load_rl_policy(tiny_run)
    assert isinstance(policy, BatchedPPOPolicy) and policy.eps == 0.2 and policy.name == "PPO-batched"
    assert policy.log_std is not None and policy.log_std.shape == (2,)


def test_a_trained_policy_flies_through_the_evaluation_suites(tiny_run, config):
    factories = {"PPO-batched": lambda cfg: load_rl_policy(tiny_run)}
    box = paper_box(factories, config, n=3, seed=0)
    assert list(box["policy"].unique()) == ["PPO-batched"] and len(box) == 3
    assert flight_test(factories, config).shape[0] == 3


def test_a_shipped_batched_actor_is_on_the_leaderboard(tiny_run, tmp_path):
    for suffix in (".json", ".safetensors"):
        shutil.copyfile(tiny_run / f"policy{suffix}", tmp_path / f"ppo_batched{suffix}")
    policies = available_policies(tmp_path)
    assert isinstance(policies["PPO-batched"](None), BatchedPPOPolicy)


@pytest.mark.parametrize(
    "args, option",
    [
        (["--gamma", "1.5"], "--gamma"),
        (["--gae-lambda", "0"], "--gae-lambda"),
        (["--envs", "0"], "--envs"),
        (["--envs", "15"], "--envs"),  # not a multiple of the two delay groups
        (["--activation", "sigmoid"], "--activation"),
        (["--hidden", "0"], "--hidden"),
        (["--delays", "0.001"], "--delays"),  # not a whole number of 2 ms physics steps
        (["--hold-time", "-1"], "--hold-time"),
        (["--power-weight", "2"], "--power-weight"),  # the env's own refusal, under the option that set it
        (["--minibatches", "1000"], "--minibatches"),
        (["--learning-rate", "nan"], "--learning-rate"),
        (["--steps", "0"], "--steps"),
        (["--val-n", "0"], "--val-n"),
    ],
)
def test_bad_options_are_refused_naming_them_before_anything_is_written(tmp_path, capsys, args, option):
    out = tmp_path / "run"
    with pytest.raises(SystemExit) as exc:
        main([*TINY, "--steps", "1024", "--out", str(out), *args])
    assert exc.value.code == 2
    assert option in capsys.readouterr().err
    assert not out.exists()


def test_a_rerun_with_other_settings_is_refused_naming_what_differs(tiny_run, tmp_path, capsys):
    out = tmp_path / "run"
    shutil.copytree(tiny_run, out)
    (out / "summary.json").unlink()  # unfinished: its checkpoints would be resumed
    before = sorted(p.name for p in (out / "checkpoints").iterdir())
    with pytest.raises(SystemExit) as exc:
        _run(out, "--gamma", "0.99", "--hold-time", "0.5")
    err = capsys.readouterr().err
    assert exc.value.code == 2 and "--gamma was 0.999, is 0.99" in err and "--hold-time was 2.0, is 0.5" in err
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == before


def test_a_finished_run_is_refused_without_overwrite(tiny_run, capsys):
    with pytest.raises(SystemExit) as exc:
        _run(tiny_run)
    assert exc.value.code == 2 and "--overwrite" in capsys.readouterr().err


def test_the_throughput_benchmark_smoke_run_measures_both_learners(tmp_path):
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        spec = importlib.util.spec_from_file_location(
            "bench_rl_throughput", ROOT / "benchmarks" / "bench_rl_throughput.py"
        )
        assert spec is not None and spec.loader is not None
        bench = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(bench)
        table = bench.main(["--smoke", "--out", str(tmp_path)])
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    assert list(table["learner"]) == ["batched PPO (train.ppo_batched)", "SB3 PPO (train.rl)"]
    assert (table["env_steps_per_s"] > 0).all()
    assert pd.read_csv(tmp_path / "rl_throughput_smoke.csv").shape[0] == 2
    assert (tmp_path / "rl_throughput_smoke.md").read_text().startswith("| learner")


def test_the_recipe_states_every_setting_of_its_run_and_they_train():
    from train.ppo_batched import _parser, parse_settings
    from train.recipe import load_recipe

    stage = load_recipe(ROOT / "recipes" / "ppo_batched.toml")["stage"][0]
    assert stage["kind"] == "ppo_batched"
    stated = {a for a in stage["args"] if a.startswith("--")}
    assert {"--" + f.replace("_", "-") for f in PPOSettings.__dataclass_fields__} <= stated
    assert parse_settings(_parser().parse_args(stage["args"])).check() == []
