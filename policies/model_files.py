"""A saved network is two files, ``NAME.json`` (what it is) and ``NAME.safetensors`` (its tensors).

Both the G&CNet and the exported imitation policies are stored this way; loading
reads JSON and safetensors only, never a pickle. The description records the
sha256 of the weights file (``weights_sha256``); loading refuses weights whose
bytes do not match it, and weights that are not finite.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

__all__ = ["model_files", "read_model", "write_model", "sha256_file", "json_safe", "HASH_KEY"]

HASH_KEY = "weights_sha256"
"""The description's field holding the sha256 (hex) of the ``.safetensors`` file's bytes."""

T = TypeVar("T")


def model_files(path: str | Path) -> tuple[Path, Path]:
    """(weights, description) of the model at prefix ``path``, e.g. ``models/gcnet_eps0.2``.

    Suffixes are appended, never substituted, so prefixes may contain dots.
    """
    path = Path(path)
    if path.name.endswith((".json", ".safetensors")):
        path = path.with_name(path.name.rsplit(".", 1)[0])
    return path.with_name(path.name + ".safetensors"), path.with_name(path.name + ".json")


def sha256_file(path: str | Path) -> str:
    """The sha256 (hex) of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def json_safe(value: Any) -> Any:
    """``value`` with every non-finite float replaced by None: JSON has no NaN (an empty split's MAE)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    return value


def _file_mode() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


def write_model(
    path: str | Path, save: Callable[[str], None], header: dict, default: Callable[[Any], Any] | None = None
) -> tuple[Path, Path]:
    """Write the weights (``save(weights_path)``), then the description ``header`` with their sha256.

    safetensors writes its file with mode 0600; it gets the usual mode for a new
    file (0644 under umask 022), as the description does.
    """
    weights, meta = model_files(path)
    weights.parent.mkdir(parents=True, exist_ok=True)
    save(str(weights))
    os.chmod(weights, _file_mode())
    text = json.dumps(json_safe({**header, HASH_KEY: sha256_file(weights)}), indent=2, allow_nan=False, default=default)
    meta.write_text(text)
    return weights, meta


def _finite(tensor: Any) -> bool:
    if hasattr(tensor, "is_floating_point"):  # torch
        return bool(not tensor.is_floating_point() or tensor.isfinite().all())
    arr = np.asarray(tensor)
    return bool(arr.dtype.kind not in "fc" or np.isfinite(arr).all())


def read_description(path: str | Path, kind: str) -> tuple[Path, Path, dict]:
    """(weights path, description path, description) of the model at ``path``: both files must exist
    (``FileNotFoundError`` naming the missing one) and the description must be a JSON object
    (``ValueError`` naming the file)."""
    weights, meta = model_files(path)
    for f in (meta, weights):
        if not f.is_file():
            raise FileNotFoundError(f"{kind} file missing: {f} (a model is a .json and a .safetensors file)")
    try:
        header = json.loads(meta.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"corrupt {kind} description {meta}: {exc}") from exc
    if not isinstance(header, dict):
        raise ValueError(f"corrupt {kind} description {meta}: the description is not a JSON object")
    return weights, meta, header


def read_model(
    path: str | Path, kind: str, parse: Callable[[dict], T], load: Callable[[str], Mapping[str, Any]]
) -> tuple[T, dict, Mapping[str, Any], Path, Path]:
    """(parsed description, raw description, tensors, weights path, description path) of the model at ``path``.

    ``parse`` turns the description's JSON object into the loader's config and
    raises ``KeyError``/``TypeError``/``ValueError`` for one it cannot read;
    ``load`` is a safetensors ``load_file``. Raises ``FileNotFoundError`` naming a
    missing file and ``ValueError`` naming a corrupt one (``kind`` says what it is):
    unreadable, not matching the recorded sha256, or holding NaN or inf. A description
    without a sha256 (none is shipped so) is read without that check.
    """
    from safetensors import SafetensorError

    weights, meta, header = read_description(path, kind)
    try:
        config = parse(header)
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"corrupt {kind} description {meta}: {exc}") from exc
    try:
        tensors = load(str(weights))
    except (SafetensorError, OSError, ValueError) as exc:
        raise ValueError(f"corrupt {kind} weights file {weights}: {exc}") from exc
    bad = sorted(name for name, t in tensors.items() if not _finite(t))
    if bad:
        raise ValueError(f"{kind} weights file {weights} holds non-finite weights (NaN or inf) in {bad}")
    recorded = header.get(HASH_KEY)
    if recorded is not None and sha256_file(weights) != recorded:
        raise ValueError(
            f"{kind} weights file {weights} does not match the sha256 recorded in {meta} "
            "(the file was changed or replaced)"
        )
    return config, header, tensors, weights, meta
