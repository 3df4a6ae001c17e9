"""A saved network is two files, ``NAME.json`` (what it is) and ``NAME.safetensors`` (its tensors).

Both the G&CNet and the exported imitation policies are stored this way; loading
reads JSON and safetensors only, never a pickle.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Callable, Mapping, TypeVar

__all__ = ["model_files", "read_model"]

T = TypeVar("T")


def model_files(path: str | Path) -> tuple[Path, Path]:
    """(weights, description) of the model at prefix ``path``, e.g. ``models/gcnet_eps0.2``.

    Suffixes are appended, never substituted, so prefixes may contain dots.
    """
    path = Path(path)
    if path.name.endswith((".json", ".safetensors")):
        path = path.with_name(path.name.rsplit(".", 1)[0])
    return path.with_name(path.name + ".safetensors"), path.with_name(path.name + ".json")


def read_model(path: str | Path, kind: str, parse: Callable[[dict], T],
               load: Callable[[str], Mapping[str, Any]]) -> tuple[T, dict, Mapping[str, Any], Path, Path]:
    """(parsed description, raw description, tensors, weights path, description path) of the model at ``path``.

    ``parse`` turns the description's JSON object into the loader's config and
    raises ``KeyError``/``TypeError``/``ValueError`` for one it cannot read;
    ``load`` is a safetensors ``load_file``. Raises ``FileNotFoundError`` naming a
    missing file and ``ValueError`` naming a corrupt one (``kind`` says what it is).
    """
    from safetensors import SafetensorError

    weights, meta = model_files(path)
    for f in (meta, weights):
        if not f.is_file():
            raise FileNotFoundError(f"{kind} file missing: {f} (a model is a .json and a .safetensors file)")
    try:
        header = json.loads(meta.read_text())
        if not isinstance(header, dict):
            raise ValueError("the description is not a JSON object")
        config = parse(header)
    except (json.JSONDecodeError, UnicodeDecodeError, KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"corrupt {kind} description {meta}: {exc}") from exc
    try:
        tensors = load(str(weights))
    except (SafetensorError, OSError, ValueError) as exc:
        raise ValueError(f"corrupt {kind} weights file {weights}: {exc}") from exc
    return config, header, tensors, weights, meta
