"""imitation integration: dataset conversion, the bc and dagger commands, the pickle-free export.

Needs the imitation install (``scripts/setup_env.sh imitation``); ``conftest.py``
leaves this file out of the modern install's collection. Datasets are tiny
(K = 21 nodes, a few dozen trajectories) and made here; the DAgger test runs
the real CasADi expert.
"""

import json
from types import MethodType

import gymnasium as gym
import numpy as np
import pandas as pd
import pytest
import torch
from imitation.data import rollout, types
from stable_baselines3.common.policies import ActorCriticPolicy
from stable_baselines3.common.vec_env import DummyVecEnv

from expert.dataset import DatasetSpec, generate, load_dataset, load_manifest
from expert.policy import ExpertPolicy
from policies.imitation_policy import ImitationPolicy, model_files
from train.imitation_data import frame_to_trajectories, frame_to_transitions, subset_ids, trajectories_to_frame
from train.imitation_il import (
    DAggerConfig,
    ExpertLabeler,
    TrainConfig,
    _train_dagger_args,
    collect_round,
    export_policy,
    main,
    make_bc,
    make_policy,
    train_dagger,
)
from train.imitation_rounds import _fragments

K = 21
# imitation 1.0.1 calls float() on a loss tensor that requires grad when it logs; harmless.
pytestmark = pytest.mark.filterwarnings("ignore:Converting a tensor with requires_grad:UserWarning")
STATES = ["x", "z", "vx", "vz", "theta", "q"]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    out = tmp_path_factory.mktemp("imitation-dataset")
    generate(
        DatasetSpec(n=40, eps=0.2, seed=5, K=K, shard_size=20, library_size=16),
        out,
        workers=1,
        progress=False,
        log=lambda m: None,
    )
    return out


@pytest.fixture(scope="module")
def frame(dataset):
    return load_dataset(dataset)


@pytest.fixture
def spaces():
    env = gym.make("Quad2DTarget-v0")
    yield env.observation_space, env.action_space
    env.close()


# ---------------------------------------------------------------------------
# Conversion
# ---------------------------------------------------------------------------
def test_each_trajectory_holds_the_k_node_states_and_the_first_k_minus_1_controls(frame):
    trajs = frame_to_trajectories(frame)
    ids = np.unique(frame["traj_id"])
    assert len(trajs) == len(ids)
    one = frame[frame["traj_id"] == ids[3]].sort_values("node")
    t = trajs[3]
    assert t.obs.shape == (K, 6) and t.acts.shape == (K - 1, 2)
    np.testing.assert_array_equal(t.obs, one[STATES].to_numpy(np.float32))
    np.testing.assert_array_equal(t.acts, one[["u1", "u2"]].to_numpy(np.float32)[:-1])
    assert t.terminal and t.infos is None


def test_trajectories_use_the_dtype_and_shape_of_the_env_spaces(frame, spaces):
    obs_space, act_space = spaces
    for t in frame_to_trajectories(frame):
        assert t.obs.dtype == obs_space.dtype and t.obs.shape[1:] == obs_space.shape
        assert t.acts.dtype == act_space.dtype and all(act_space.contains(a) for a in t.acts)


def test_dataset_node_state_is_the_env_observation_because_the_target_is_the_origin(frame):
    env = gym.make("Quad2DTarget-v0")
    t = frame_to_trajectories(frame)[0]
    state = frame[frame["traj_id"] == frame["traj_id"].min()].sort_values("node")[STATES].to_numpy()[5]
    obs, _ = env.reset(options={"state": state, "target": (0.0, 0.0)})
    np.testing.assert_array_equal(obs, t.obs[5])
    shifted = state.copy()
    shifted[:2] += (3.0, -2.0)
    obs, _ = env.reset(options={"state": shifted, "target": (3.0, -2.0)})
    np.testing.assert_allclose(obs, t.obs[5], atol=1e-5)
    env.close()


def test_frame_round_trips_through_trajectories_at_float32_with_the_last_control_unknown(frame):
    ids = np.unique(frame["traj_id"])
    back = trajectories_to_frame(frame_to_trajectories(frame), ids)
    f = frame.sort_values(["traj_id", "node"], ignore_index=True)
    np.testing.assert_array_equal(back["traj_id"], f["traj_id"])
    np.testing.assert_array_equal(back["node"], f["node"])
    np.testing.assert_array_equal(back[STATES].to_numpy(), f[STATES].to_numpy(np.float32).astype(np.float64))
    last = back["node"] == K - 1
    np.testing.assert_array_equal(
        back.loc[~last, ["u1", "u2"]].to_numpy(), f.loc[~last, ["u1", "u2"]].to_numpy(np.float32).astype(np.float64)
    )
    assert back.loc[last, ["u1", "u2"]].isna().all().all()


def test_trajectories_round_trip_through_a_frame_unchanged(frame):
    trajs = frame_to_trajectories(frame)
    # The last node's control is unknown (NaN) in the frame; any finite stand-in is dropped again.
    again = frame_to_trajectories(trajectories_to_frame(trajs).fillna(0.0))
    assert all(a == b for a, b in zip(trajs, again)) and len(again) == len(trajs)


def test_transitions_flatten_every_trajectory_with_a_done_at_each_end(frame):
    trans = frame_to_transitions(frame)
    n = frame["traj_id"].nunique()
    assert isinstance(trans, types.Transitions) and len(trans) == n * (K - 1)
    assert trans.obs.dtype == np.float32 and trans.acts.dtype == np.float32
    assert trans.dones.sum() == n and trans.dones[K - 2] and not trans.dones[: K - 2].any()
    np.testing.assert_array_equal(trans.next_obs[: K - 1], frame_to_trajectories(frame)[0].obs[1:])


def test_frame_missing_a_column_is_refused(frame):
    with pytest.raises(ValueError, match=r"missing columns \['u2'\]"):
        frame_to_trajectories(frame.drop(columns="u2"))


def test_frame_with_non_finite_values_is_refused(frame):
    bad = frame.copy()
    bad.loc[7, "vx"] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        frame_to_trajectories(bad)
    bad = frame.copy()
    bad.loc[9, "u1"] = np.inf
    with pytest.raises(ValueError, match="non-finite"):
        frame_to_trajectories(bad)


def test_trajectory_with_a_missing_node_is_refused(frame):
    with pytest.raises(ValueError, match=f"must have {K} nodes"):
        frame_to_trajectories(frame.drop(index=frame.index[(frame["node"] == 4)][:1]))


def test_node_count_other_than_the_expected_one_is_refused(frame):
    with pytest.raises(ValueError, match="must have 81 nodes"):
        frame_to_trajectories(frame, nodes=81)


def test_repeated_node_is_refused(frame):
    bad = frame.copy()
    bad.loc[bad["node"] == 3, "node"] = 2
    with pytest.raises(ValueError, match="nodes must be 0..20 once each"):
        frame_to_trajectories(bad)


def test_trajectory_not_ending_at_the_origin_is_refused(frame):
    bad = frame.copy()
    bad.loc[bad["node"] == K - 1, "x"] += 0.5
    with pytest.raises(ValueError, match="end at rest at the origin"):
        frame_to_trajectories(bad)


def test_subset_draws_distinct_training_ids_reproducibly_and_never_validation_ones(frame):
    a, b = subset_ids(frame, 10, seed=1), subset_ids(frame, 10, seed=1)
    np.testing.assert_array_equal(a, b)
    assert len(set(a)) == 10 and set(a).isdisjoint(subset_ids(frame, None, split="val"))
    with pytest.raises(ValueError, match="asked for 1000"):
        subset_ids(frame, 1000)


# ---------------------------------------------------------------------------
# Export
# ---------------------------------------------------------------------------
def _trained_policy(frame, spaces, batches=30):
    trans = frame_to_transitions(frame)
    cfg = TrainConfig(batch_size=32, seed=3)
    policy = make_policy(*spaces, trans.obs, cfg)
    trainer, _ = make_bc(policy, trans.obs, trans.acts, cfg)
    trainer.train(n_batches=batches, progress_bar=False)
    return trainer.policy


def test_exported_network_gives_the_actions_of_the_sb3_deterministic_predict(frame, spaces, tmp_path):
    policy = _trained_policy(frame, spaces)
    export_policy(policy, tmp_path / "p", {"eps": 0.2})
    loaded = ImitationPolicy.load(tmp_path / "p")
    rng = np.random.default_rng(0)
    box = [10, 10, 5, 5, 1, 1]
    obs = (rng.uniform(-1, 1, (3000, 6)) * box * rng.choice([1, 100], (3000, 1))).astype(np.float32)
    expected, _ = policy.predict(obs, deterministic=True)
    inside = (expected > 0) & (expected < 1)
    assert inside.any() and not inside.all()  # both clipped and interior actions are compared
    np.testing.assert_allclose(loaded.act(obs), expected, atol=2e-6)
    np.testing.assert_allclose(loaded.act(obs[11]), policy.predict(obs[11], deterministic=True)[0], atol=2e-6)


def test_export_refuses_a_policy_without_the_input_standardisation(spaces, tmp_path):
    plain = ActorCriticPolicy(*spaces, lambda _: 1e-3, net_arch=dict(pi=[8], vf=[]))
    with pytest.raises(ValueError, match="StandardizeExtractor"):
        export_policy(plain, tmp_path / "p")


def test_policy_has_the_gcnet_architecture(frame, spaces):
    policy = make_policy(*spaces, frame_to_transitions(frame).obs)
    modules = list(policy.mlp_extractor.policy_net) + [policy.action_net]
    linear = [m for m in modules if isinstance(m, torch.nn.Linear)]
    assert [(m.in_features, m.out_features) for m in linear] == [(6, 100), (100, 100), (100, 100), (100, 2)]
    assert all(isinstance(m, torch.nn.Softplus) for m in modules if not isinstance(m, torch.nn.Linear))


# ---------------------------------------------------------------------------
# Commands
# ---------------------------------------------------------------------------
def _common(dataset, out, seed=2):
    return [
        "--data",
        str(dataset),
        "--out",
        str(out),
        "--trajectories",
        "16",
        "--val-trajectories",
        "4",
        "--epochs",
        "3",
        "--batch-size",
        "64",
        "--seed",
        str(seed),
        "--no-progress",
    ]


def test_bc_command_trains_a_tiny_budget_and_saves_a_model_that_reloads(dataset, tmp_path):
    argv = ["bc", *_common(dataset, tmp_path / "bc")]
    meta = main(argv)
    policy = ImitationPolicy.load(tmp_path / "bc")
    saved = json.loads(model_files(tmp_path / "bc")[1].read_text())["metadata"]
    assert saved["command"] == "python -m train.imitation_il " + " ".join(argv)
    assert saved["trajectories"] == 16 and saved["samples"] == 16 * (K - 1) and saved["seed"] == 2
    assert saved == json.loads(json.dumps(meta))
    history = pd.read_csv(tmp_path / "bc.history.csv")
    assert list(history["epoch"]) == [0, 1, 2, 3] and history["loss"][1:].notna().all()
    assert history["val_mae_u1"].iloc[-1] < history["val_mae_u1"].iloc[0]  # it learned something
    u = policy.act(np.zeros((3, 6)))
    assert u.shape == (3, 2) and (0 <= u).all() and (u <= 1).all()


def test_bc_command_reports_a_missing_dataset_as_a_usage_error(tmp_path):
    with pytest.raises(SystemExit) as exc:
        main(["bc", "--data", str(tmp_path / "nothing"), "--out", str(tmp_path / "m")])
    assert exc.value.code == 2


@pytest.mark.parametrize("final", [[], ["--final-batches", "7"]], ids=["constant lr", "annealed"])
def test_dagger_round_zero_is_the_bc_model_of_the_same_seed(dataset, tmp_path, final):
    main(["bc", *_common(dataset, tmp_path / "bc"), *final])
    main(["dagger", *_common(dataset, tmp_path / "dg"), "--rounds", "0", *final])
    from safetensors.numpy import load_file

    a, b = load_file(str(tmp_path / "bc.safetensors")), load_file(str(tmp_path / "dg.safetensors"))
    assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)


def test_final_batches_anneal_the_learning_rate_to_zero_and_leave_it_as_configured(frame, spaces):
    from train.imitation_il import anneal

    trans = frame_to_transitions(frame)
    config = TrainConfig(seed=1, final_batches=4, lr=2e-3)
    policy = make_policy(*spaces, trans.obs, config)
    trainer, _ = make_bc(policy, trans.obs, trans.acts, config)
    seen, step = [], trainer.optimizer.step

    def spy(optimizer, *args, **kwargs):  # the rate each update uses
        seen.append(optimizer.param_groups[0]["lr"])
        return step(*args, **kwargs)

    trainer.optimizer.step = MethodType(spy, trainer.optimizer)  # bound, as lr schedulers expect
    before = {k: v.clone() for k, v in policy.state_dict().items()}
    anneal(trainer, config)
    np.testing.assert_allclose(seen, [2e-3 * 0.5 * (1 + np.cos(np.pi * k / 4)) for k in range(4)])
    assert trainer.optimizer.param_groups[0]["lr"] == 2e-3
    assert any(not torch.equal(before[k], v) for k, v in policy.state_dict().items())


def test_bc_history_records_the_annealing_pass(dataset, tmp_path):
    meta = main(["bc", *_common(dataset, tmp_path / "bc"), "--final-batches", "5"])
    history = pd.read_csv(tmp_path / "bc.history.csv")
    assert list(history["phase"]) == ["start"] + ["constant lr"] * 3 + ["anneal (5 batches)"]
    assert meta["train"]["final_batches"] == 5 and meta["batches"] == 3 * (16 * (K - 1) // 64) + 5


@pytest.fixture(scope="module")
def two_rounds(dataset, tmp_path_factory):
    """A two-round DAgger run with the real expert: (its metadata, its output prefix)."""
    out = tmp_path_factory.mktemp("dagger-two-rounds") / "dg"
    meta = main(
        [
            "dagger",
            *_common(dataset, out),
            "--rounds",
            "2",
            "--episodes",
            "2",
            "--label-every",
            "40",
            "--round-batches",
            "10",
            "--max-episode-time",
            "2",
        ]
    )
    return meta, out


def test_dagger_runs_two_rounds_with_the_real_expert_and_accounts_for_every_query(two_rounds):
    meta, out = two_rounds
    rounds = pd.read_csv(f"{out}.rounds.csv")
    failed = pd.read_csv(f"{out}.failed_labels.csv")
    assert list(rounds["round"]) == [0, 1, 2] and list(rounds["beta"]) == [1.0, 0.0, 0.0]
    later = rounds.iloc[1:]
    assert (later["env_steps"] > 0).all() and (later["expert_queries"] > 0).all()
    # Every query is either a new training sample or a recorded failure, never both.
    assert (later["expert_queries"] == later["new_samples"] + later["failed_labels"]).all()
    aggregate = 16 * (K - 1) + np.concatenate([[0], np.cumsum(later["new_samples"])])
    np.testing.assert_array_equal(rounds["total_samples"], aggregate)
    assert len(failed) == rounds["failed_labels"].sum() == meta["failed_labels"]
    assert meta["expert_queries"] == later["expert_queries"].sum() and meta["env_steps"] == later["env_steps"].sum()
    assert meta["samples"] == rounds["total_samples"].iloc[-1]
    for col in ("loss", "wall_s", "val_mae_u1"):
        assert rounds[col].notna().all()
    ImitationPolicy.load(out)


def test_dagger_keeps_every_expert_label_it_paid_for(two_rounds, dataset, tmp_path):
    meta, out = two_rounds
    labels = pd.read_parquet(f"{out}.labels.parquet")
    rounds = pd.read_csv(f"{out}.rounds.csv")
    assert list(labels.columns) == ["round", *STATES, "u1", "u2"]
    assert len(labels) == meta["dagger_samples"] == rounds["new_samples"][1:].sum()
    np.testing.assert_array_equal(
        labels.groupby("round").size().reindex([1, 2], fill_value=0), rounds["new_samples"][1:]
    )
    assert labels[["u1", "u2"]].apply(np.isfinite).all().all()
    main(["dagger", *_common(dataset, tmp_path / "r0"), "--rounds", "0"])
    assert pd.read_parquet(tmp_path / "r0.labels.parquet").empty  # round 0 is the dataset, already on disk


def test_killed_dagger_run_resumes_at_its_next_round_and_ends_with_the_uninterrupted_model(dataset, tmp_path):
    from safetensors.numpy import load_file

    def argv(out):
        return [
            "dagger",
            *_common(dataset, tmp_path / out),
            "--rounds",
            "2",
            "--episodes",
            "2",
            "--label-every",
            "40",
            "--round-batches",
            "10",
            "--max-episode-time",
            "2",
        ]

    main(argv("whole"))

    class Killed(Exception):
        pass

    def kill_after_round_1(row):
        if row["round"] == 1:
            raise Killed

    args = _train_dagger_args(argv("killed"))
    with pytest.raises(Killed):
        train_dagger(*args, on_round=kill_after_round_1)
    checkpoint = tmp_path / "killed.checkpoint.pt"
    assert checkpoint.is_file() and not (tmp_path / "killed.safetensors").exists()
    meta = main(argv("killed"))
    assert meta["resumes"] == 1 and not checkpoint.exists()
    a, b = load_file(str(tmp_path / "whole.safetensors")), load_file(str(tmp_path / "killed.safetensors"))
    assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a)
    cols = ["round", "env_steps", "expert_queries", "new_samples", "total_samples", "loss", "val_mae_u1"]
    pd.testing.assert_frame_equal(
        pd.read_csv(tmp_path / "whole.rounds.csv")[cols], pd.read_csv(tmp_path / "killed.rounds.csv")[cols]
    )


def test_dagger_checkpoint_of_other_settings_is_refused(dataset, tmp_path):
    base = [
        "dagger",
        *_common(dataset, tmp_path / "dg"),
        "--episodes",
        "2",
        "--label-every",
        "40",
        "--round-batches",
        "5",
        "--max-episode-time",
        "1",
    ]

    def stop(row):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        train_dagger(*_train_dagger_args([*base, "--rounds", "1"]), on_round=stop)
    with pytest.raises(SystemExit) as exc:
        main([*base, "--rounds", "3"])
    assert exc.value.code == 2 and (tmp_path / "dg.checkpoint.pt").is_file()


def test_dagger_rollouts_fly_in_the_perturbed_environment_they_are_given(dataset, tmp_path):
    argv = [
        "dagger",
        *_common(dataset, tmp_path / "dg"),
        "--rounds",
        "1",
        "--episodes",
        "2",
        "--label-every",
        "40",
        "--round-batches",
        "5",
        "--max-episode-time",
        "1",
        "--rollout-env",
        '{"delay": 0.036}',
        "--name",
        "DAgger-delay(eps=0.2)",
    ]
    meta = main(argv)
    assert meta["dagger"]["rollout_env"] == {"delay": 0.036}
    assert meta["name"] == ImitationPolicy.load(tmp_path / "dg").name == "DAgger-delay(eps=0.2)"
    with pytest.raises(ValueError, match="wind"):
        DAggerConfig(rollout_env={"wind": 3.0})
    with pytest.raises(ValueError, match="cannot bias observations"):
        DAggerConfig(rollout_env={"observation_bias": (0, 0, 0, 0, 0.1, 0)})


class _RecordingLabeler(ExpertLabeler):
    """The real expert's labeller, keeping every batch of states it was asked about."""

    def __init__(self, expert):
        super().__init__(expert)
        self.asked = []

    def __call__(self, states):
        self.asked.append(np.array(states, dtype=np.float64))
        return super().__call__(states)


def test_delay_aware_labels_answer_for_the_state_the_delayed_command_lands_on(dataset, frame, spaces):
    from quad2d_env.simulator import carry_forward

    policy = make_policy(*spaces, frame_to_transitions(frame).obs, TrainConfig(seed=1))
    manifest = load_manifest(dataset)
    labeler = _RecordingLabeler(ExpertPolicy(eps=manifest["eps"], K=manifest["K"]))
    make = lambda: gym.make("Quad2DTarget-v0", delay=0.036, max_episode_steps=6)  # noqa: E731
    config = DAggerConfig(label_every=2, delay_aware=True, rollout_env={"delay": 0.036})
    collect_round(policy, DummyVecEnv([make] * 2), labeler, config, 0.0, np.random.default_rng(0), 7)
    # Fly the same deterministic episodes again and carry each labelled state through the delay line.
    venv = DummyVecEnv([make] * 2)
    venv.seed(7)
    obs = venv.reset()
    expected = []
    for step in range(6):
        if step % 2 == 0:
            pending = np.stack([e.unwrapped.pending_commands() for e in venv.envs])
            expected.append(carry_forward(venv.envs[0].unwrapped.config, obs, pending))
        obs, *_ = venv.step(policy.predict(obs, deterministic=True)[0])
    assert len(labeler.asked) == len(expected) == 3
    for (
        asked,
        want,
    ) in zip(labeler.asked, expected):
        np.testing.assert_allclose(asked, want.astype(np.float32), rtol=0, atol=1e-6)
    assert np.abs(labeler.asked[-1] - labeler.asked[0]).max() > 1e-3  # the rollout moved


def test_dagger_episodes_cycle_through_a_list_of_rollout_envs_with_delay_aware_labels(dataset, tmp_path):
    envs = '[{"delay": 0.0}, {"delay": 0.036}]'
    argv = [
        "dagger",
        *_common(dataset, tmp_path / "dg"),
        "--rounds",
        "1",
        "--episodes",
        "2",
        "--label-every",
        "40",
        "--round-batches",
        "5",
        "--max-episode-time",
        "1",
        "--rollout-env",
        envs,
        "--delay-aware",
    ]
    meta = main(argv)
    assert meta["dagger"]["rollout_env"] == json.loads(envs) and meta["dagger"]["delay_aware"] is True
    assert DAggerConfig(rollout_env=json.loads(envs)).rollout_envs == json.loads(envs)
    assert DAggerConfig(rollout_env={"delay": 0.018}).rollout_envs == [{"delay": 0.018}]


@pytest.mark.parametrize(
    "bad, match",
    [
        ({"rollout_env": []}, "non-empty list"),
        ({"rollout_env": "delay"}, "mapping of gym.make overrides"),
        ({"rollout_env": [{"delay": 0.018}, 3]}, "non-empty list"),
        ({"rollout_env": [{}, {"wind": 1.0}]}, "wind"),
        ({"rollout_env": {"motor_time_constant": 0.05}, "delay_aware": True}, "without motor lag"),
    ],
)
def test_dagger_config_names_what_is_wrong_with_the_rollout_envs(bad, match):
    with pytest.raises(ValueError, match=match):
        DAggerConfig(**bad)


def test_round_labels_only_successful_expert_answers_and_records_the_rest(dataset, frame, spaces):
    # An untrained policy tumbles out of the box: the expert cannot solve from some of its states.
    trans = frame_to_transitions(frame)
    policy = make_policy(*spaces, trans.obs, TrainConfig(seed=1))
    manifest = load_manifest(dataset)
    labeler = ExpertLabeler(ExpertPolicy(eps=manifest["eps"], K=manifest["K"]))
    venv = DummyVecEnv([lambda: gym.make("Quad2DTarget-v0", max_episode_steps=300)] * 2)
    data = collect_round(policy, venv, labeler, DAggerConfig(label_every=30), 0.0, np.random.default_rng(0), 4)
    acts = np.concatenate([t.acts for t in data.trajectories]) if data.trajectories else np.zeros((0, 2))
    assert data.failed and data.samples  # both kinds of answer occur from these tumbling flights
    assert len(acts) == data.samples and np.isfinite(acts).all()
    assert data.samples + len(data.failed) == data.queries == labeler.queries
    assert len(data.failed) == labeler.failures
    assert all(np.isfinite([f[s] for s in STATES]).all() for f in data.failed)


def test_failed_label_closes_a_fragment_and_carries_no_action():
    o = [np.full(6, i, dtype=np.float32) for i in range(6)]
    a = [np.full(2, i / 10, dtype=np.float32) for i in range(6)]
    records = [(o[0], a[0]), (o[1], a[1]), (o[2], None), (o[3], a[3]), (o[4], None), (o[5], a[5])]
    frags = _fragments(records, np.full(6, 9, dtype=np.float32), terminal=True)
    assert [len(f) for f in frags] == [2, 1, 1]
    np.testing.assert_array_equal(frags[0].obs, np.stack([o[0], o[1], o[2]]))
    np.testing.assert_array_equal(frags[1].acts, np.stack([a[3]]))
    assert not frags[0].terminal and not frags[1].terminal and frags[2].terminal
    np.testing.assert_array_equal(frags[2].obs[-1], np.full(6, 9))
    flat = rollout.flatten_trajectories(frags)
    assert not np.isin([0.2, 0.4], flat.acts).any() and len(flat) == 4
