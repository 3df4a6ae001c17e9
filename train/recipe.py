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

``kind = "ppo_batched"`` runs ``python -m train.ppo_batched ARGS`` (a run folder, done when its
``summary.json`` is written); its actor ships with a copy of the model prefix ``OUT/policy``.
``kind = "refine"`` runs ``python -m train.refine ARGS`` (closed-loop refinement of a G&CNet: a
model prefix, done when its JSON is written, as a bc stage).

Resuming: each stage is skipped when its output is already there and complete
(a dataset's manifest says ``complete``, a model's JSON exists, an RL run's
``summary.json`` exists, a copied model's files match its source's) and was made by the
stage as the recipe now has it. For that, a stage that completes records beside its output
(``OUT.recipe.json``) everything that produced it: its kind, its fields, its args by option
(``args --eps``; options that change nothing, such as ``--workers``, left out), and for each
earlier stage's output it reads, that stage's record in turn (a digest). A stage whose record
differs from the recipe (its args were edited, or a stage it reads from was) is refused,
naming the stage and what differs, unless ``--rerun-changed``: then it is run again, its old
output replaced (``--overwrite --restart`` for bc and rl; a dataset folder is deleted first).
A complete output with no record (made before recipes recorded them, or by hand) is refused
too, unless ``--accept-unrecorded`` records the recipe's arguments for it. A copy stage is
keyed on its source's content instead; a missing source is refused. Every refusal that can
be known at the start comes before any stage runs. A stage that was stopped midway resumes,
since every command it runs resumes. Paths are relative to ``--root`` (the repository by default).
"""

from __future__ import annotations

import argparse
import filecmp
import hashlib
import json
import shutil
import subprocess
import sys
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Any

from train.run_settings import differences, read_settings, record_settings

__all__ = ["load_recipe", "run_recipe", "stage_done", "stage_status", "stage_record"]

ROOT = Path(__file__).resolve().parents[1]
KINDS = {"git", "dataset", "course_data", "bc", "course_dagger", "rl", "ppo_batched", "refine", "copy"}
_MODEL_SUFFIXES = (".json", ".safetensors")
RL_RUN_FILES = ("model.zip", "summary.json", "learning_curve.csv", "learning_curve.png", "checkpoint_selection.csv")
"""What a copy stage ships from an RL run folder (``python -m train.rl --out``): the checkpoints stay behind."""
_MODULES = {
    "dataset": "expert.dataset",
    "course_data": "expert.course_data",
    "bc": "train.bc",
    "course_dagger": "train.course_dagger",
    "rl": "train.rl",
    "ppo_batched": "train.ppo_batched",
    "refine": "train.refine",
}
_FIELDS = {"git": ("commit", "path", "out"), **{kind: ("args",) for kind in _MODULES}, "copy": ("from", "to")}
"""The fields each kind needs (besides ``kind``); no other field is known."""
_NO_EFFECT = {
    "dataset": {"--workers", "--backend", "--ray-address", "--no-progress"},
    "course_data": {"--workers"},
    "course_dagger": {"--workers"},
    "ppo_batched": {"--quiet"},
    "refine": {"--workers", "--no-progress"},
}
"""Options that change how a stage runs but not its output: editing them does not make it a changed stage."""
_REPLACE_FLAGS = {kind: ("--overwrite", "--restart") for kind in ("bc", "rl", "ppo_batched", "refine")}
"""What a rerun of a changed stage adds to the command so that it replaces its old output."""
_FOLDER_KINDS = ("dataset", "course_data", "course_dagger")
"""Kinds whose output folder refuses other settings: a rerun of a changed stage deletes it first."""


def _check_stage(stage: Any, i: int) -> str | None:
    """What is wrong with stage ``i`` (a table of known fields, each of its type), or None."""
    if not isinstance(stage, dict):
        return f"stage {i} is not a table of fields ([[stage]] then key = value lines), got {stage!r}"
    kind = stage.get("kind")
    if kind not in KINDS:
        return f"stage {i} has kind {kind!r}; known: {sorted(KINDS)}"
    where = f"stage {i} ({kind})"
    missing = [k for k in _FIELDS[kind] if k not in stage]
    if missing:
        return f"{where} is missing {missing}"
    unknown = sorted(set(stage) - {"kind", *_FIELDS[kind]})
    if unknown:
        return f"{where} has unknown fields {unknown}; a {kind} stage has {list(_FIELDS[kind])}"
    for field in _FIELDS[kind]:
        value = stage[field]
        if field == "args":
            if not isinstance(value, list):  # a string would be passed one character at a time
                return f'{where}: args must be a list of strings such as ["--out", "x"], got {value!r}'
            bad = [(j, a) for j, a in enumerate(value) if not isinstance(a, str)]
            if bad:
                return f"{where}: args[{bad[0][0]}] must be a string (quote it), got {bad[0][1]!r}"
        elif not isinstance(value, str) or not value:
            return f"{where}: {field} must be a non-empty string, got {value!r}"
    if kind in _MODULES and _arg(stage["args"], "--out") is None:
        return f"{where} args must name --out (where its output goes)"
    return None


def load_recipe(path: Path) -> dict:
    """The recipe at ``path``, checked: a name and a list of stages of known kinds with what each needs."""
    try:
        recipe = tomllib.loads(Path(path).read_text())
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ValueError(f"recipe {path}: {exc}") from None
    stages = recipe.get("stage")
    if not isinstance(recipe.get("name"), str) or not isinstance(stages, list) or not stages:
        raise ValueError(f'recipe {path}: needs name = "..." and at least one [[stage]]')
    for i, stage in enumerate(stages, 1):
        problem = _check_stage(stage, i)
        if problem:
            raise ValueError(f"recipe {path}: {problem}")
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


def _output(stage: dict) -> str | None:
    """Where a stage writes (a model prefix or a folder); None for a copy, which is keyed on content."""
    return stage["out"] if stage["kind"] == "git" else None if stage["kind"] == "copy" else _out(stage)


def _source_problem(stage: dict, root: Path) -> str | None:
    """What is missing from a copy stage's source, or None: a copy of nothing used to count as done."""
    src = stage["from"]
    if (root / src).is_dir():
        lacking = [f for f in RL_RUN_FILES[:2] if not (root / src / f).is_file()]
        return f"its source folder {src} lacks {lacking} (not a finished RL run)" if lacking else None
    lacking = [src + s for s in _MODEL_SUFFIXES if not (root / (src + s)).is_file()]
    if len(lacking) == len(_MODEL_SUFFIXES):
        return f"its source {src} is missing (no folder {src}, no model {src}.json / .safetensors)"
    return f"its source model {src} lacks {lacking}" if lacking else None


def _read_json(path: Path) -> dict:
    try:
        found = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path} is not readable JSON ({exc})") from None
    if not isinstance(found, dict):
        raise ValueError(f"{path} is not a JSON object")
    return found


def stage_done(stage: dict, root: Path) -> bool:
    """Whether ``stage``'s output is already there and complete (:func:`stage_status` also asks what made it).

    A copy stage whose source is missing is a ``ValueError`` naming it.
    """
    kind = stage["kind"]
    if kind == "git":
        return all((root / (stage["out"] + s)).is_file() for s in _MODEL_SUFFIXES)
    if kind in ("dataset", "course_data", "course_dagger"):  # each writes complete into its manifest last
        manifest = root / _out(stage) / "manifest.json"
        return manifest.is_file() and bool(_read_json(manifest).get("complete"))
    if kind in ("bc", "refine"):  # each writes the model's JSON last, after its weights
        return (root / (_out(stage) + ".json")).is_file()
    if kind in ("rl", "ppo_batched"):  # both write summary.json last, after the model
        return (root / _out(stage) / "summary.json").is_file()
    problem = _source_problem(stage, root)
    if problem:
        raise ValueError(problem)
    if (root / stage["from"]).is_dir():
        pairs = [(root / stage["from"] / f, root / stage["to"] / f) for f in RL_RUN_FILES]
    else:
        pairs = [(root / (stage["from"] + s), root / (stage["to"] + s)) for s in _MODEL_SUFFIXES]
    return all(b.is_file() and filecmp.cmp(a, b, shallow=False) for a, b in pairs if a.is_file())


def _options(kind: str, args: list[str]) -> dict[str, list[str]]:
    """``args`` by option: ``{"args": [positional...], "args --eps": ["0.2"], ...}``, the no-effect ones left out.

    By option, so that reordering the args does not make a stage changed."""
    view: dict[str, list[str]] = {}
    key = "args"
    for token in args:
        if token.startswith("--") and len(token) > 2:
            flag, eq, value = token.partition("=")
            key = f"args {flag}"
            view.setdefault(key, [])
            if eq:
                view[key].append(value)
        else:
            view.setdefault(key, []).append(token)
    return {k: v for k, v in view.items() if k.removeprefix("args ") not in _NO_EFFECT.get(kind, ())}


def _digest(record: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps(record, sort_keys=True).encode()).hexdigest()[:16]


def stage_record(stages: list[dict], i: int) -> dict[str, Any]:
    """What produces the output of ``stages[i]`` (0-based), as recorded beside it: its kind and fields,
    its args by option, and for each earlier stage's output it names, the digest of that stage's record."""
    stage = stages[i]
    record: dict[str, Any] = {k: v for k, v in stage.items() if k != "args"}
    record |= _options(stage["kind"], stage.get("args", []))
    names = {Path(t) for t in stage.get("args", [])}
    made_by = {Path(out): j for j, earlier in enumerate(stages[:i]) if (out := _output(earlier)) is not None}
    for name in sorted(names & set(made_by), key=str):
        j = made_by[name]
        record[f"input {name} (made by stage {j + 1}, its record's digest)"] = _digest(stage_record(stages, j))
    return record


def _record_path(root: Path, output: str) -> Path:
    target = root / output
    return target.with_name(target.name + ".recipe.json")


def stage_status(stages: list[dict], i: int, root: Path) -> tuple[str, list[str]]:
    """``("todo", [])`` (output missing or incomplete), ``("done", [])``, ``("changed", what differs)``
    or ``("unrecorded", [])`` (complete, but nothing says what made it), for ``stages[i]`` (0-based)."""
    stage = stages[i]
    if not stage_done(stage, root):
        return "todo", []
    output = _output(stage)
    if output is None:  # a copy: done is its files equal to its source's
        return "done", []
    recorded = read_settings(_record_path(root, output))
    if recorded is None:
        return "unrecorded", []
    diff = differences(recorded, stage_record(stages, i))
    return ("changed", diff) if diff else ("done", [])


def _run_stage(stage: dict, root: Path, replace: bool = False) -> None:
    """Run ``stage``; ``replace``: it is a changed stage, whose old output is to be replaced."""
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
        args = list(stage["args"])
        if replace and kind in _FOLDER_KINDS:  # the command refuses a folder of other settings
            shutil.rmtree(root / _out(stage))
        elif replace:
            args += [flag for flag in _REPLACE_FLAGS.get(kind, ()) if flag not in args]
        module = _MODULES[kind]
        print("$ python -m " + module + " " + " ".join(args), flush=True)
        subprocess.run([sys.executable, "-m", module, *args], cwd=root, check=True)
    elif (root / stage["from"]).is_dir():
        (root / stage["to"]).mkdir(parents=True, exist_ok=True)
        for name in RL_RUN_FILES:
            if (root / stage["from"] / name).is_file():
                shutil.copyfile(root / stage["from"] / name, root / stage["to"] / name)
    else:
        (root / stage["to"]).parent.mkdir(parents=True, exist_ok=True)  # a model prefix in a new folder
        for suffix in (*_MODEL_SUFFIXES, ".mae.csv", ".history.csv"):
            src = root / (stage["from"] + suffix)
            if src.is_file():
                shutil.copyfile(src, root / (stage["to"] + suffix))


def _refusal(stages: list[dict], i: int, root: Path, rerun_changed: bool, accept_unrecorded: bool) -> str | None:
    """Why stage ``i`` (0-based) may not go on as the flags allow, or None; its status otherwise decides."""
    stage = stages[i]
    where = f"stage {i + 1} ({stage['kind']})"
    try:
        status, diff = stage_status(stages, i, root)
    except ValueError as exc:
        return f"{where}: {exc}"
    if status == "changed" and not rerun_changed:
        return (
            f"{where}: its output {_output(stage)} was made with other arguments than the recipe's: "
            f"{'; '.join(diff)}. Pass --rerun-changed to rerun it (replacing its output), or restore them"
        )
    if status == "unrecorded" and not accept_unrecorded:
        return (
            f"{where}: its output {_output(stage)} is there but records nothing of what made it (made before"
            " recipes recorded it, or by hand). Pass --accept-unrecorded to take it as made by the recipe's"
            f" arguments, or delete it to rerun the stage"
        )
    return None


def run_recipe(
    path: Path,
    root: Path = ROOT,
    log: Callable[[str], object] = print,
    rerun_changed: bool = False,
    accept_unrecorded: bool = False,
) -> list[str]:
    """Run every stage of the recipe at ``path`` that is not done yet; returns what happened per stage.

    ``ValueError`` for a stage to refuse (:func:`stage_status`): every refusal known at the start
    (all but a copy of an earlier stage's output) before any stage runs.
    """
    stages = load_recipe(path)["stage"]
    outputs = [_output(s) for s in stages]
    early = [
        problem
        for i, stage in enumerate(stages)
        if not (stage["kind"] == "copy" and Path(stage["from"]) in {Path(o) for o in outputs[:i] if o})
        and (problem := _refusal(stages, i, root, rerun_changed, accept_unrecorded))
    ]
    if early:
        raise ValueError(f"recipe {path}: " + f"\nrecipe {path}: ".join(early))
    report = []
    for i, stage in enumerate(stages):
        where = f"stage {i + 1} ({stage['kind']})"
        problem = _refusal(stages, i, root, rerun_changed, accept_unrecorded)
        if problem:
            raise ValueError(f"recipe {path}: {problem}")
        status, _ = stage_status(stages, i, root)
        output = outputs[i]
        if status == "done":
            report.append(f"{where}: done already, skipped")
        elif status == "unrecorded":  # --accept-unrecorded
            report.append(f"{where}: done already (unrecorded; the recipe's arguments recorded for it), skipped")
        else:
            _run_stage(stage, root, replace=status == "changed")
            if not stage_done(stage, root):
                raise ValueError(f"recipe {path}: {where} ran, but its output {output or stage['to']} is incomplete")
            report.append(f"{where}: {'ran again (its arguments changed)' if status == 'changed' else 'ran'}")
        if output is not None and status != "done":
            record_settings(_record_path(root, output), stage_record(stages, i))
        log(report[-1])
    return report


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(
        prog="python -m train.recipe", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("recipe", type=Path, help="a recipe file, e.g. recipes/gcnet_eps0.2.toml")
    parser.add_argument(
        "--root", type=Path, default=ROOT, help="where the recipe's paths start (default: the repository)"
    )
    parser.add_argument(
        "--rerun-changed",
        action="store_true",
        help="rerun a stage whose output was made with other arguments than the recipe's, replacing it",
    )
    parser.add_argument(
        "--accept-unrecorded",
        action="store_true",
        help="take a complete output that records nothing of what made it as made by the recipe's arguments",
    )
    args = parser.parse_args(argv)
    if not args.root.is_dir():
        parser.error(f"--root {args.root} is not a folder")
    try:
        run_recipe(args.recipe, args.root, rerun_changed=args.rerun_changed, accept_unrecorded=args.accept_unrecorded)
    except ValueError as exc:
        parser.error(str(exc))
    except subprocess.CalledProcessError as exc:
        parser.exit(
            1, f"{args.recipe}: a stage failed ({' '.join(map(str, exc.cmd))}); rerun the same command to resume\n"
        )


if __name__ == "__main__":
    main()
