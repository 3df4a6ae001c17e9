"""The package installs from a wheel and works outside the checkout: models found through importlib.resources."""

import os
import platform
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    """The wheel of this checkout, unpacked as site-packages would hold it (the dependencies are the venv's)."""
    tmp = tmp_path_factory.mktemp("wheel")
    build = subprocess.run(
        [
            sys.executable,
            "-m",
            "pip",
            "wheel",
            "--no-deps",
            "--no-build-isolation",
            "-q",
            "-w",
            str(tmp / "dist"),
            str(ROOT),
        ],
        capture_output=True,
        text=True,
    )
    assert build.returncode == 0, build.stderr
    assert "warning" not in build.stderr.lower(), build.stderr
    (wheel,) = (tmp / "dist").glob("quad2d-*.whl")
    site = tmp / "site"
    with zipfile.ZipFile(wheel) as z:
        z.extractall(site)
    return site


def _run(site: Path, code: str, tmp: Path) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "QUAD2D_CACHE"}
    env["XDG_CACHE_HOME"] = str(tmp / "xdg")
    prelude = f"import sys; sys.path.insert(0, {str(site)!r})\n"
    return subprocess.run([sys.executable, "-c", prelude + code], cwd=tmp, env=env, capture_output=True, text=True)


def test_the_wheel_holds_the_shipped_models_and_the_type_marker(installed):
    for name in ("gcnet_eps0.2.safetensors", "gcnet_eps0.2.json", "gcnet_eps0.5.safetensors", "ppo/model.zip"):
        assert (installed / "policies" / "models" / name).is_file(), name
    for package in ("quad2d_env", "policies", "expert", "evaluate", "train"):
        assert (installed / package / "py.typed").is_file(), package


def test_an_installed_copy_flies_its_shipped_networks_and_caches_outside_site_packages(installed, tmp_path):
    code = (
        "import numpy as np, evaluate, gymnasium as gym, quad2d_env\n"
        "from evaluate.registry import shipped_gcnet, MODELS\n"
        "from evaluate.workspace import cache_dir, repository\n"
        "from policies.gcnet import GCNetPolicy\n"
        "assert evaluate.__file__.startswith(sys.path[0]), evaluate.__file__\n"
        "assert str(MODELS).startswith(sys.path[0]) and repository() is None\n"
        "policy = GCNetPolicy.load(shipped_gcnet(0.2))\n"
        "env = gym.make('Quad2DTarget-v0')\n"
        "obs, _ = env.reset(seed=0)\n"
        "obs, *_ = env.step(policy.act(np.asarray(obs, np.float64)))\n"
        "print(cache_dir())\n"
    )
    out = _run(installed, code, tmp_path)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip().splitlines()[-1] == str(tmp_path / "xdg" / "quad2d")


def test_an_installed_copy_refuses_to_rewrite_the_leaderboard_naming_why(installed, tmp_path):
    out = _run(installed, "from evaluate.leaderboard import main\nmain(['--write'])\n", tmp_path)
    assert out.returncode == 2 and "needs a source checkout" in out.stderr, out.stderr


@pytest.mark.skipif(
    platform.machine() != "x86_64" or shutil.which("objdump") is None,
    reason="the check reads x86-64 machine code with objdump",
)
def test_the_wheels_kernel_is_generic_code_that_runs_on_any_x86_64(installed):
    (kernel,) = (installed / "quad2d_env").glob("_sim*.so")
    code = subprocess.run(["objdump", "-d", str(kernel)], capture_output=True, text=True, check=True).stdout
    assert "%ymm" not in code and "%zmm" not in code  # AVX / AVX-512 registers: not on every x86-64 CPU
