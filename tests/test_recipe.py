"""One recipe, one command: a CI-sized recipe replays, then skips what is done."""

import json
from pathlib import Path

import pytest

from train.recipe import load_recipe, run_recipe, stage_done

ROOT = Path(__file__).resolve().parents[1]

TINY = """
name = "tiny"
[[stage]]
kind = "dataset"
args = ["--n", "12", "--eps", "0.5", "--out", "data/tiny", "--seed", "0", "--workers", "1", "--library-size", "0",
        "--shard-size", "6", "--no-progress"]
[[stage]]
kind = "bc"
args = ["--data", "data/tiny", "--out", "models/tiny", "--epochs", "1", "--seed", "0", "--hold-labels",
        "--hold-synthetic", "50"]
[[stage]]
kind = "copy"
from = "models/tiny"
to = "shipped"
"""


@pytest.mark.slow
def test_a_recipe_replays_every_stage_then_skips_what_is_done(tmp_path):
    recipe = tmp_path / "tiny.toml"
    recipe.write_text(TINY)
    first = run_recipe(recipe, tmp_path, log=lambda *_: None)
    assert [line.endswith("ran") for line in first] == [True, True, True]
    meta = json.loads((tmp_path / "shipped.json").read_text())
    assert meta["metadata"]["hold_labels"]["synthetic"] == 50
    made = meta["metadata"]["provenance"]  # what made it: commit, versions, date, data
    assert made["versions"]["torch"] and made["date"].endswith("UTC") and len(made["manifest_keys"]) == 1
    assert made["manifest_keys"][0] == json.loads((tmp_path / "data/tiny/manifest.json").read_text())["content_key"]
    assert (tmp_path / "shipped.safetensors").read_bytes() == (tmp_path / "models/tiny.safetensors").read_bytes()
    second = run_recipe(recipe, tmp_path, log=lambda *_: None)
    assert all(line.endswith("skipped") for line in second)


def test_every_shipped_recipe_parses_and_names_its_stages():
    recipes = sorted((ROOT / "recipes").glob("*.toml"))
    assert {p.stem for p in recipes} >= {"gcnet_eps0.2", "gcnet_eps0.5"}
    for path in recipes:
        recipe = load_recipe(path)
        assert recipe["stage"][-1]["kind"] == "copy" and recipe["stage"][-1]["to"].startswith("policies/models/")


def test_a_stage_of_unknown_kind_is_refused_naming_it(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\n[[stage]]\nkind = "train"\nargs = []\n')
    with pytest.raises(ValueError, match="stage 1 has kind 'train'"):
        load_recipe(bad)


@pytest.mark.parametrize("kind", ["dataset", "course_data", "bc", "course_dagger", "rl"])
def test_a_stage_without_out_is_refused_naming_it(tmp_path, kind):
    # stage_done looks for the output at --out: without it the replay crashed with a TypeError (root / None)
    bad = tmp_path / "bad.toml"
    bad.write_text(f'name = "x"\n[[stage]]\nkind = "{kind}"\nargs = ["--n", "12"]\n')
    with pytest.raises(ValueError, match=f"stage 1 \\({kind}\\) args must name --out"):
        load_recipe(bad)
    with pytest.raises(ValueError, match="must name --out"):
        stage_done({"kind": kind, "args": ["--n", "12"]}, tmp_path)


def test_an_rl_stage_is_done_once_its_run_has_a_summary(tmp_path):
    stage = {"kind": "rl", "args": ["--algo", "ppo", "--steps", "512", "--out", "runs/x"]}
    (tmp_path / "runs/x/checkpoints").mkdir(parents=True)
    assert not stage_done(stage, tmp_path)  # checkpoints only: a stopped run, to resume
    (tmp_path / "runs/x/summary.json").write_text("{}")
    assert stage_done(stage, tmp_path)


def test_copying_an_rl_run_folder_ships_its_files_but_not_its_checkpoints(tmp_path):
    run = tmp_path / "runs/x"
    (run / "checkpoints").mkdir(parents=True)
    (run / "checkpoints/ppo_512_steps.zip").write_bytes(b"ckpt")
    for name in ("model.zip", "summary.json", "learning_curve.csv"):
        (run / name).write_text(name)
    recipe = tmp_path / "ship.toml"
    recipe.write_text('name = "x"\n[[stage]]\nkind = "copy"\nfrom = "runs/x"\nto = "shipped/x"\n')
    assert run_recipe(recipe, tmp_path, log=lambda *_: None) == ["stage 1 (copy): ran"]
    assert sorted(p.name for p in (tmp_path / "shipped/x").iterdir()) == [
        "learning_curve.csv",
        "model.zip",
        "summary.json",
    ]
    assert run_recipe(recipe, tmp_path, log=lambda *_: None) == ["stage 1 (copy): done already, skipped"]
    (run / "model.zip").write_text("retrained")
    assert not stage_done(load_recipe(recipe)["stage"][0], tmp_path)


@pytest.mark.parametrize("kind", ["course_data", "course_dagger"])
def test_a_course_data_stage_is_done_once_its_manifest_says_complete(tmp_path, kind):
    stage = {"kind": kind, "args": ["--courses", "3", "--eps", "0.2", "--out", "data/c"]}
    (tmp_path / "data/c").mkdir(parents=True)
    (tmp_path / "data/c/manifest.json").write_text(json.dumps({"complete": False}))
    assert not stage_done(stage, tmp_path)  # a stopped run, to resume
    (tmp_path / "data/c/manifest.json").write_text(json.dumps({"complete": True}))
    assert stage_done(stage, tmp_path)
