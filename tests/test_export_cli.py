"""The command line of policies.export refuses every output it cannot write well, before writing anything.

Each refusal is a clear error naming the option (``--c`` or ``--onnx``), exit code 2, and the disk as it
was: the model's files and every other file under the test's directory byte for byte unchanged.
"""

import hashlib
import shutil
from pathlib import Path

import pytest

from policies import export

MODEL = Path(__file__).resolve().parents[1] / "policies" / "models" / "gcnet_eps0.2"
NAME = "model"
"""The C prefix of the copy's export (``export.c_name`` of ``model``)."""


@pytest.fixture
def disk(tmp_path) -> Path:
    """A copy of a shipped model (``model.json``, ``model.safetensors``), a plain file ``file``, an empty
    directory ``dir``, a directory ``hdir`` where the C header ``NAME.h`` is a directory, and a symlink
    ``link.onnx`` to the model's description."""
    for suffix in (".json", ".safetensors"):
        shutil.copy(MODEL.with_name(MODEL.name + suffix), tmp_path / f"model{suffix}")
    (tmp_path / "file").write_text("not a directory\n")
    (tmp_path / "dir").mkdir()
    (tmp_path / "hdir" / f"{NAME}.h").mkdir(parents=True)
    (tmp_path / "link.onnx").symlink_to(tmp_path / "model.json")
    return tmp_path


def _tree(root: Path) -> dict[str, str]:
    """Every path under ``root``: a file's sha256, "dir" or the target of a symlink."""
    tree = {}
    for path in sorted(root.rglob("*")):
        key = str(path.relative_to(root))
        if path.is_symlink():
            tree[key] = f"-> {path.readlink()}"
        elif path.is_dir():
            tree[key] = "dir"
        else:
            tree[key] = hashlib.sha256(path.read_bytes()).hexdigest()
    return tree


OWN = "is the model's own file"
REFUSALS = [
    ("onnx-onto-the-description", ["--onnx", "model.json"], "--onnx", f"{OWN} model.json"),
    ("onnx-onto-the-weights", ["--onnx", "model.safetensors"], "--onnx", f"{OWN} model.safetensors"),
    ("onnx-through-a-symlink-to-the-model", ["--onnx", "link.onnx"], "--onnx", f"{OWN} model.json"),
    ("onnx-through-dotdot-to-the-model", ["--onnx", "dir/../model.json"], "--onnx", f"{OWN} model.json"),
    ("c-onto-the-weights", ["--c", "model.safetensors"], "--c", f"{OWN} model.safetensors"),
    ("c-onto-the-description", ["--c", "model.json"], "--c", f"{OWN} model.json"),
    ("c-dir-is-a-file", ["--c", "file"], "--c", "is a file; it takes the directory"),
    ("c-dir-under-a-file", ["--c", "file/out"], "--c", "cannot be made: {root}/file is a file, not a directory"),
    ("c-header-is-a-directory", ["--c", "hdir"], "--c", "is a directory; it takes the file to write"),
    ("onnx-is-a-directory", ["--onnx", "dir"], "--onnx", "is a directory; it takes the file to write"),
    ("onnx-under-a-file", ["--onnx", "file/x.onnx"], "--onnx", "cannot be made: {root}/file is a file"),
    ("onnx-onto-the-c-source", ["--c", "out", "--onnx", f"out/{NAME}.c"], "--onnx", "is also a file --c writes"),
    ("good-c-with-bad-onnx", ["--c", "out", "--onnx", "dir"], "--onnx", "is a directory"),
]


@pytest.mark.parametrize("argv, option, phrase", [r[1:] for r in REFUSALS], ids=[r[0] for r in REFUSALS])
def test_refused_output_exits_2_naming_the_option_and_changes_nothing(disk, capsys, argv, option, phrase):
    before = _tree(disk)
    args = [str(disk / "model"), *(a if a.startswith("--") else str(disk / a) for a in argv)]
    with pytest.raises(SystemExit) as exc:
        export.main(args)
    err = capsys.readouterr().err
    assert exc.value.code == 2, err
    assert f"error: {option} {disk}/" in err and phrase.format(root=disk) in err, err
    assert _tree(disk) == before


def test_export_into_a_fresh_directory_and_file_is_not_refused(disk, capsys):
    """The checks leave the ordinary command alone: a new directory for the C, a new file for the ONNX."""
    assert export.main([str(disk / "model"), "--c", str(disk / "out"), "--onnx", str(disk / "dir" / "m.onnx")]) == 0
    assert sorted(p.name for p in (disk / "out").iterdir()) == [f"{NAME}.c", f"{NAME}.h"]
    assert (disk / "dir" / "m.onnx").stat().st_size > 0
