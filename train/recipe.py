"""One recipe per shipped model: ``python -m train.recipe recipes/NAME.toml`` replays it.

A recipe is a TOML file of stages, run in order:

```toml
name = "gcnet_eps0.5"
[[stage]]
kind = "git"               # a file from this repository's history (a network a stage starts from)
commit = "a6b363c"
path = "policies/models/gcnet_eps0.5"     # a model path prefix: .json and .safetensors
out = "data/init/gcnet_eps0.5_3x100"
[[stage]]
kind = "dataset"           # python -m expert.dataset ARGS
args = ["--n", "8000", "--eps", "0.5", "--out", "data/eps0.5", "--seed", "0"]
[[stage]]
kind = "bc"                # python -m train.bc ARGS
args = ["--data", "data/eps0.5", "--init", "data/init/gcnet_eps0.5_3x100", "--out", "data/models/x", ...]
[[stage]]
kind = "copy"              # ship: copy a model's files to their place in the repository
from = "data/models/x"
to = "policies/models/gcnet_eps0.5"
```

The goal-conditioned G&CNet's data and DAgger rounds are stages too: ``kind = "course_data"``
(``python -m expert.course_data ARGS``) and ``kind = "course_dagger"`` (``python -m
train.course_dagger ARGS``), each done when its ``--out`` manifest says ``complete``.

An RL baseline is a run folder rather than a model prefix:

```toml
[[stage]]
kind = "rl"                # python -m train.rl ARGS
args = ["--algo", "ppo", "--env", "waypoints", "--steps", "16000000", "--out", "runs/ppo_course"]
[[stage]]
kind = "copy"              # from a run folder: its shipped files (RL_RUN_FILES), not its checkpoints
from = "runs/ppo_course"
to = "policies/models/ppo_course"
```

Resuming: each stage is skipped when its output is already there and complete
(a dataset's manifest says ``complete``, a model's JSON exists, an RL run's
``summary.json`` exists, a copied model's files match). A stage that was stopped midway resumes, since every command
it runs resumes. Paths are relative to ``--root`` (the repository by default).
"""

from __future__ import annotations

import argparse
import filecmp
import json
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

__all__ = ["load_recipe", "run_recipe", "stage_done"]

ROOT = Path(__file__).resolve().parents[1]
KINDS = {"git", "dataset", "course_data", "bc", "course_dagger", "rl", "copy"}
_MODEL_SUFFIXES = (".json", ".safetensors")
RL_RUN_FILES = ("model.zip", "summary.json", "learning_curve.csv", "learning_curve.png", "checkpoint_selection.csv")
"""What a copy stage ships from an RL run folder (``python -m train.rl --out``): the checkpoints stay behind."""
_MODULES = {
    "dataset": "expert.dataset",
    "course_data": "expert.course_data",
    "bc": "train.bc",
    "course_dagger": "train.course_dagger",
    "rl": "train.rl",
}


def load_recipe(path: Path) -> dict:
    """The recipe at ``path``, checked: a name and a list of stages of known kinds with what each needs."""
    try:
        recipe = tomllib.loads(Path(path).read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ValueError(f"recipe {path}: {exc}") from None
    stages = recipe.get("stage")
    if not isinstance(recipe.get("name"), str) or not isinstance(stages, list) or not stages:
        raise ValueError(f'recipe {path}: needs name = "..." and at least one [[stage]]')
    need = {
        "git": ("commit", "path", "out"),
        **{module_kind: ("args",) for module_kind in _MODULES},
        "copy": ("from", "to"),
    }
    for i, stage in enumerate(stages, 1):
        kind = stage.get("kind")
        if kind not in KINDS:
            raise ValueError(f"recipe {path}: stage {i} has kind {kind!r}; known: {sorted(KINDS)}")
        missing = [k for k in need[kind] if k not in stage]
        if missing:
            raise ValueError(f"recipe {path}: stage {i} ({kind}) is missing {missing}")
        if kind in _MODULES and _arg(stage["args"], "--out") is None:
            raise ValueError(f"recipe {path}: stage {i} ({kind}) args must name --out (where its output goes)")
    return recipe


def _arg(args: list[str], flag: str) -> str | None:
    return args[args.index(flag) + 1] if flag in args and args.index(flag) + 1 < len(args) else None


def _out(stage: dict) -> str:
    """The ``--out`` of a dataset, bc or rl stage: where :func:`stage_done` looks for its output."""
    out = _arg(stage["args"], "--out")
    if out is None:
        raise ValueError(
            f"a {stage['kind']} stage's args must name --out (where its output goes), got {stage['args']!r}"
        )
    return out


def stage_done(stage: dict, root: Path) -> bool:
    """Whether ``stage``'s output is already there and complete."""
    kind = stage["kind"]
    if kind == "git":
        return all((root / (stage["out"] + s)).is_file() for s in _MODEL_SUFFIXES)
    if kind in ("dataset", "course_data", "course_dagger"):  # each writes complete into its manifest last
        manifest = root / _out(stage) / "manifest.json"
        return manifest.is_file() and bool(json.loads(manifest.read_text()).get("complete"))
    if kind == "bc":
        return (root / (_out(stage) + ".json")).is_file()
    if kind == "rl":  # train.rl writes summary.json last, after the model
        return (root / _out(stage) / "summary.json").is_file()
    if (root / stage["from"]).is_dir():
        return all(
            (root / stage["to"] / f).is_file()
            and filecmp.cmp(root / stage["from"] / f, root / stage["to"] / f, shallow=False)
            for f in RL_RUN_FILES
            if (root / stage["from"] / f).is_file()
        )
    return all(
        (root / (stage["to"] + s)).is_file()
        and filecmp.cmp(root / (stage["from"] + s), root / (stage["to"] + s), shallow=False)
        for s in _MODEL_SUFFIXES
        if (root / (stage["from"] + s)).is_file()
    )


def _run_stage(stage: dict, root: Path) -> None:
    kind = stage["kind"]
    if kind == "git":
        for suffix in _MODEL_SUFFIXES:
            blob = subprocess.run(
                ["git", "show", f"{stage['commit']}:{stage['path']}{suffix}"], cwd=root, capture_output=True, check=True
            ).stdout
            out = root / (stage["out"] + suffix)
            out.parent.mkdir(parents=True, exist_ok=True)
            out.write_bytes(blob)
    elif kind in _MODULES:
        module = _MODULES[kind]
        print("$ python -m " + module + " " + " ".join(stage["args"]), flush=True)
        subprocess.run([sys.executable, "-m", module, *stage["args"]], cwd=root, check=True)
    elif (root / stage["from"]).is_dir():
        (root / stage["to"]).mkdir(parents=True, exist_ok=True)
        for name in RL_RUN_FILES:
            if (root / stage["from"] / name).is_file():
                shutil.copyfile(root / stage["from"] / name, root / stage["to"] / name)
    else:
        for suffix in (*_MODEL_SUFFIXES, ".mae.csv", ".history.csv"):
            src = root / (stage["from"] + suffix)
            if src.is_file():
                shutil.copyfile(src, root / (stage["to"] + suffix))


def run_recipe(path: Path, root: Path = ROOT, log=print) -> list[str]:
    """Run every stage of the recipe at ``path`` that is not done yet; returns what happened per stage."""
    recipe = load_recipe(path)
    report = []
    for i, stage in enumerate(recipe["stage"], 1):
        if stage_done(stage, root):
            report.append(f"stage {i} ({stage['kind']}): done already, skipped")
        else:
            _run_stage(stage, root)
            report.append(f"stage {i} ({stage['kind']}): ran")
        log(report[-1])
    return report


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("recipe", type=Path, help="a recipe file, e.g. recipes/gcnet_eps0.2.toml")
    parser.add_argument(
        "--root", type=Path, default=ROOT, help="where the recipe's paths start (default: the repository)"
    )
    args = parser.parse_args(argv)
    try:
        run_recipe(args.recipe, args.root)
    except ValueError as exc:
        parser.error(str(exc))
    except subprocess.CalledProcessError as exc:
        parser.exit(
            1, f"{args.recipe}: a stage failed ({' '.join(map(str, exc.cmd))}); rerun the same command to resume\n"
        )


if __name__ == "__main__":
    main()
