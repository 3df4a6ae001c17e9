"""Reruns that resume or refuse (issue 30): train.rl, train.recipe and train.course_dagger.

A rerun with the same settings resumes; one with other settings, onto a finished run, or
with a bad option is refused with exit code 2 and a message naming the option or field,
and leaves every file as it was. The runs refused are real ones, as small as they come.
"""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from train import course_dagger, recipe, rl

ROOT = Path(__file__).resolve().parents[1]
MODELS = ROOT / "policies" / "models"
PPO = ["--algo", "ppo", "--steps", "512", "--envs", "2", "--eval-n", "1", "--checkpoint-every", "256", "--last"]
DAGGER = ["--courses", "1", "--delays", "0", "--states", "1", "--every", "50"]


def snapshot(*folders: Path) -> dict[str, tuple[int, int]]:
    """Every file and folder under ``folders``: (size, mtime) by path, so a write, a new file or a new folder shows."""
    found = {}
    for folder in folders:
        for p in [folder, *folder.rglob("*")] if folder.exists() else []:
            found[str(p)] = (p.stat().st_size if p.is_file() else -1, p.stat().st_mtime_ns)
    return found


@pytest.fixture(scope="module")
def ppo_run(tmp_path_factory) -> Path:
    """A finished tiny PPO run: checkpoints at 256 and 512 env steps, its settings and summary."""
    out = tmp_path_factory.mktemp("ppo") / "run"
    rl.main([*PPO, "--out", str(out)])
    return out


@pytest.fixture(scope="module")
def dagger_run(tmp_path_factory) -> Path:
    """A finished tiny course-DAgger round: one course flown with the shipped goal network, one state labelled."""
    out = tmp_path_factory.mktemp("dagger") / "r1"
    course_dagger.main(["--model", str(MODELS / "gcnet_goal_eps0.2"), *DAGGER, "--out", str(out)])
    return out


@pytest.fixture(scope="module")
def other_goal_model(tmp_path_factory) -> Path:
    """Another 8-input network: the shipped stop-at-target G&CNet given zero-weight goal inputs."""
    from policies.gcnet import add_goal_inputs, load_gcnet, save_gcnet

    path = tmp_path_factory.mktemp("models") / "gate_to_gate"
    save_gcnet(add_goal_inputs(load_gcnet(MODELS / "gcnet_eps0.2"), np.zeros((1, 2))), path)
    return path


def git_repo(root: Path) -> list[str]:
    """A repository at ``root`` with two commits of a model ``m`` (.json, .safetensors); their hashes."""
    root.mkdir(parents=True, exist_ok=True)
    git = ["git", "-c", "user.name=test", "-c", "user.email=test@example.com"]
    subprocess.run([*git, "init", "-q"], cwd=root, check=True)
    commits = []
    for weights in ("A", "B"):
        (root / "m.json").write_text('{"m": 1}')
        (root / "m.safetensors").write_text(weights)
        subprocess.run([*git, "add", "m.json", "m.safetensors"], cwd=root, check=True)
        subprocess.run([*git, "commit", "-qm", weights], cwd=root, check=True)
        commits.append(subprocess.run([*git, "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True).stdout)
    return [c.strip() for c in commits]


def git_recipe(commit: str, extra: str = "") -> str:
    return f'name = "x"\n[[stage]]\nkind = "git"\ncommit = "{commit}"\npath = "m"\nout = "init/m"\n{extra}'


@pytest.fixture
def places(tmp_path, ppo_run, dagger_run, other_goal_model) -> dict[str, Path]:
    """The folders and files the cases name ({name} in their arguments), made afresh for each case."""
    stopped = tmp_path / "ppo_stopped"  # a run stopped after its last checkpoint: no model, no summary
    shutil.copytree(ppo_run, stopped)
    (stopped / "summary.json").unlink()
    (stopped / "model.zip").unlink()
    shutil.copytree(MODELS / "ppo", tmp_path / "shipped_ppo")
    repo = tmp_path / "repo"
    a, b = git_repo(repo)
    (repo / "recorded.toml").write_text(git_recipe(a))
    recipe.run_recipe(repo / "recorded.toml", repo, log=lambda *_: None)  # init/m made by commit a, recorded
    (repo / "changed.toml").write_text(git_recipe(b))
    shutil.copytree(ppo_run, repo / "runs" / "ppo")  # an RL run the recipe adopts, then changes the args of
    rl_stage = '[[stage]]\nkind = "rl"\nargs = [{}]\n'
    args = ", ".join(f'"{a}"' for a in [*PPO, "--out", "runs/ppo"])
    (repo / "rl.toml").write_text(git_recipe(a, rl_stage.format(args)))
    recipe.run_recipe(repo / "rl.toml", repo, log=lambda *_: None, accept_unrecorded=True)
    (repo / "rl_changed.toml").write_text(git_recipe(a, rl_stage.format(args.replace('"512"', '"1024"'))))
    shutil.copytree(repo / "init", repo / "unrecorded")
    (repo / "unrecorded" / "m.recipe.json").unlink()
    (repo / "unrecorded.toml").write_text(git_recipe(a).replace('out = "init/m"', 'out = "unrecorded/m"'))
    bad = {
        "not_a_table": 'name = "x"\nstage = [1]\n',
        "from_a_number": 'name = "x"\n[[stage]]\nkind = "copy"\nfrom = 3\nto = "x"\n',
        "arg_a_number": 'name = "x"\n[[stage]]\nkind = "bc"\nargs = ["--out", 5]\n',
        "args_a_string": 'name = "x"\n[[stage]]\nkind = "bc"\nargs = "--out x"\n',
        "copy_of_nothing": 'name = "x"\n[[stage]]\nkind = "copy"\nfrom = "models/none"\nto = "shipped/x"\n',
    }
    for name, text in bad.items():
        (tmp_path / f"{name}.toml").write_text(text)
    return {
        "tmp": tmp_path,
        "ppo": ppo_run,
        "ppo_stopped": stopped,
        "shipped_ppo": tmp_path / "shipped_ppo",
        "dagger": dagger_run,
        "goal_model": MODELS / "gcnet_goal_eps0.2",
        "other_goal_model": other_goal_model,
        "state_model": MODELS / "gcnet_eps0.2",
        "repo": repo,
        "new": tmp_path / "new",
    }


RL_CASES = [
    ("finished run", [*PPO, "--out", "{ppo}"], r"--out .* holds a finished run .*pass --overwrite"),
    ("finished run, --restart alone", [*PPO, "--restart", "--out", "{ppo}"], "holds a finished run"),
    ("a copy of the shipped run", ["--algo", "ppo", "--steps", "512", "--out", "{shipped_ppo}"], "10000000 env steps"),
    (
        "finished run overwritten with other settings",
        [*PPO, "--overwrite", "--seed", "1", "--shaping", "0.5", "--no-normalize", "--out", "{ppo}"],
        r"--seed was 0, is 1; --shaping was 1.0, is 0.5; --no-normalize was False, is True.*--restart",
    ),
    ("stopped run resumed with another seed", [*PPO, "--seed", "3", "--out", "{ppo_stopped}"], "--seed was 0, is 3"),
    ("stopped run resumed with other --envs", [*PPO, "--envs", "4", "--out", "{ppo_stopped}"], "--envs was 2, is 4"),
]
RECIPE_CASES = [
    ("a stage that is not a table", ["{tmp}/not_a_table.toml"], r"stage 1 is not a table .*got 1"),
    ("a from that is a number", ["{tmp}/from_a_number.toml"], r"stage 1 \(copy\): from must be a .*string, got 3"),
    ("an arg that is a number", ["{tmp}/arg_a_number.toml"], r"stage 1 \(bc\): args\[1\] must be a string.*got 5"),
    ("args that are a string", ["{tmp}/args_a_string.toml"], r"stage 1 \(bc\): args must be a list of strings"),
    (
        "a copy of a missing source",
        ["{tmp}/copy_of_nothing.toml"],
        r"stage 1 \(copy\): its source models/none is missing",
    ),
    ("a root that is not there", ["{tmp}/not_a_table.toml", "--root", "{new}"], r"--root .*/new is not a folder"),
    ("a stage of another commit", ["{repo}/changed.toml", "--root", "{repo}"], r"stage 1 \(git\): .*commit was '"),
    (
        "a stage of other args",
        ["{repo}/rl_changed.toml", "--root", "{repo}"],
        r"stage 2 \(rl\): its output runs/ppo was made with other arguments.*args --steps was \['512'\], is \['1024'\]"
        r".*--rerun-changed",
    ),
    ("an output that records nothing", ["{repo}/unrecorded.toml", "--root", "{repo}"], "--accept-unrecorded"),
]
DAGGER_CASES = [
    (
        "a rerun with other options",
        ["--model", "{goal_model}", "--courses", "2", "--states", "2", "--every", "10", "--out", "{dagger}"],
        r"--courses was 1, is 2; --states was 1, is 2; --every was 50, is 10; --delays was \[0.0\], is \[0.0, 0.018\]",
    ),
    (
        "a rerun with another model",
        ["--model", "{other_goal_model}", *DAGGER, "--out", "{dagger}"],
        r"--model \(a digest of its files\) was",
    ),
    ("fewer courses than delays", ["--model", "{goal_model}", "--courses", "1", "--out", "{new}"], "2 delays need"),
    ("a bad plan radius", ["--model", "{goal_model}", "--plan-radius", "-1", "--out", "{new}"], "--plan-radius must"),
    ("an eps above 1", ["--model", "{goal_model}", "--eps", "2", "--out", "{new}"], r"--eps must lie in \[0, 1\]"),
    ("a negative delay", ["--model", "{goal_model}", "--delays", "-0.1", "--out", "{new}"], "--delays -0.1: .*>= 0"),
    ("a delay off the steps", ["--model", "{goal_model}", "--delays", "0.001", "--out", "{new}"], "--delays 0.001: "),
    ("a missing model", ["--model", "{new}/none", "--out", "{new}"], r"--model .*none: .*missing"),
    ("a network without goal inputs", ["--model", "{state_model}", "--out", "{new}"], "reads 6 inputs"),
]
CASES: list[tuple[str, Callable, list[str], str]] = [
    *((f"train.rl: {name}", rl.main, argv, phrase) for name, argv, phrase in RL_CASES),
    *((f"train.recipe: {name}", recipe.main, argv, phrase) for name, argv, phrase in RECIPE_CASES),
    *((f"train.course_dagger: {name}", course_dagger.main, argv, phrase) for name, argv, phrase in DAGGER_CASES),
]


@pytest.mark.parametrize("name, main, argv, phrase", CASES, ids=[c[0] for c in CASES])
def test_a_refused_rerun_exits_2_naming_the_option_and_changes_no_file(places, capsys, name, main, argv, phrase):
    folders = [places["tmp"], places["ppo"], places["dagger"], places["other_goal_model"].parent]
    before = snapshot(*folders)
    with pytest.raises(SystemExit) as exit_info:
        main([arg.format(**places) for arg in argv])
    assert exit_info.value.code == 2
    err = capsys.readouterr().err.replace("\n", " ")
    assert re.search(phrase, err), err
    assert snapshot(*folders) == before


def test_a_stopped_run_resumes_when_its_settings_are_the_same(places, capsys):
    settings = (places["ppo_stopped"] / "settings.json").read_bytes()
    summary = rl.main([*PPO, "--out", str(places["ppo_stopped"])])
    assert "resuming ppo from 512 env steps" in capsys.readouterr().err
    assert summary["env_steps"] == 512 and (places["ppo_stopped"] / "settings.json").read_bytes() == settings


def test_restart_with_overwrite_starts_afresh_and_records_the_new_settings(ppo_run, tmp_path, capsys):
    out = tmp_path / "run"
    shutil.copytree(ppo_run, out)
    summary = rl.main([*PPO, "--overwrite", "--restart", "--seed", "1", "--out", str(out)])
    assert "resuming" not in capsys.readouterr().err
    assert summary["seed"] == 1 and summary["env_steps"] == 512
    assert json.loads((out / "settings.json").read_text())["--seed"] == 1


def test_a_course_dagger_rerun_with_the_same_settings_resumes_without_flying_again(dagger_run):
    flown = snapshot(dagger_run / "flights.csv", dagger_run / "starts.parquet")
    before = json.loads((dagger_run / "manifest.json").read_text())["counts"]
    # --workers changes how the labels are solved, not what they are: not a setting that must match
    again = course_dagger.main(
        ["--model", str(MODELS / "gcnet_goal_eps0.2"), *DAGGER, "--workers", "2", "--out", str(dagger_run)]
    )
    assert again["counts"] == before and snapshot(dagger_run / "flights.csv", dagger_run / "starts.parquet") == flown


def test_rerun_changed_reruns_a_changed_stage_and_records_its_new_arguments(places):
    repo = places["repo"]
    recipe.main([str(repo / "changed.toml"), "--root", str(repo), "--rerun-changed"])
    assert (repo / "init/m.safetensors").read_text() == "B"
    record = json.loads((repo / "init/m.recipe.json").read_text())
    assert record["commit"] == recipe.load_recipe(repo / "changed.toml")["stage"][0]["commit"]
    assert recipe.run_recipe(repo / "changed.toml", repo, log=lambda *_: None) == [
        "stage 1 (git): done already, skipped"
    ]


def test_accept_unrecorded_records_the_recipes_arguments_without_rerunning(places):
    repo = places["repo"]
    made = snapshot(repo / "unrecorded" / "m.json", repo / "unrecorded" / "m.safetensors")
    report = recipe.run_recipe(repo / "unrecorded.toml", repo, log=lambda *_: None, accept_unrecorded=True)
    assert report[0].endswith("skipped") and "unrecorded" in report[0]
    assert json.loads((repo / "unrecorded/m.recipe.json").read_text())["out"] == "unrecorded/m"
    assert snapshot(repo / "unrecorded" / "m.json", repo / "unrecorded" / "m.safetensors") == made


def test_a_refusal_known_at_the_start_comes_before_any_stage_runs(places):
    repo = places["repo"]
    text = (repo / "rl_changed.toml").read_text().replace('out = "init/m"', 'out = "fresh/m"', 1)
    (repo / "two.toml").write_text(text)  # stage 1 not run yet, stage 2 changed
    with pytest.raises(ValueError, match=r"stage 2 \(rl\).*args --steps"):
        recipe.run_recipe(repo / "two.toml", repo, log=lambda *_: None)
    assert not (repo / "fresh").exists()


def test_a_copy_into_a_folder_that_is_not_there_creates_it(places):
    repo = places["repo"]
    (repo / "ship.toml").write_text(
        (repo / "recorded.toml").read_text() + '[[stage]]\nkind = "copy"\nfrom = "init/m"\nto = "ship/new/m"\n'
    )
    assert recipe.run_recipe(repo / "ship.toml", repo, log=lambda *_: None)[1] == "stage 2 (copy): ran"
    assert (repo / "ship/new/m.safetensors").read_bytes() == (repo / "init/m.safetensors").read_bytes()


def test_reordered_args_or_another_worker_count_leave_a_stage_as_it_was():
    args = ["--n", "12", "--eps", "0.5", "--out", "data/x", "--workers", "2"]
    other = ["--out", "data/x", "--eps", "0.5", "--workers", "8", "--n", "12"]
    record = recipe.stage_record([{"kind": "dataset", "args": args}], 0)
    assert record == recipe.stage_record([{"kind": "dataset", "args": other}], 0)
    assert record != recipe.stage_record([{"kind": "dataset", "args": [*other[:-1], "13"]}], 0)


def test_a_stage_reading_from_a_changed_stage_is_changed_too():
    def stages(commit: str) -> list[dict]:
        git = {"kind": "git", "commit": commit, "path": "m", "out": "init/m"}
        return [git, {"kind": "bc", "args": ["--data", "d", "--init", "init/m", "--out", "models/x"]}]

    # the bc stage's own args are the same: its record differs by the record of the network it starts from
    assert recipe.stage_record(stages("a"), 1) != recipe.stage_record(stages("b"), 1)


@pytest.mark.slow
def test_a_changed_rl_stage_reruns_replacing_its_run(places):
    repo = places["repo"]
    report = recipe.run_recipe(repo / "rl_changed.toml", repo, log=lambda *_: None, rerun_changed=True)
    assert report == ["stage 1 (git): done already, skipped", "stage 2 (rl): ran again (its arguments changed)"]
    assert json.loads((repo / "runs/ppo/summary.json").read_text())["env_steps"] == 1024
    assert json.loads((repo / "runs/ppo.recipe.json").read_text())["args --steps"] == ["1024"]
