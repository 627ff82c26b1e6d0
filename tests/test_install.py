"""A plain (non-editable) install ships the MJCF and works from a read-only site-packages.

The model loads from any working directory; with the install read-only, numba caches the
compiled kernels in the user's cache folder, or, where that is read-only too, in the folder
:mod:`mybot_env.numba_cache` picks, and importing never fails. Installed without extras in a
clean virtual environment, the core verbs run and a verb that needs an extra names it.
"""

import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPOSITORY = Path(__file__).resolve().parent.parent
PIP = [sys.executable, "-m", "pip", "--quiet"]


@pytest.fixture(scope="module")
def wheel(tmp_path_factory) -> Path:
    """The wheel built from a copy of the repository (the copy removed: nothing may come from
    the source tree)."""
    tmp_path = tmp_path_factory.mktemp("wheel")
    source = tmp_path / "source"
    shutil.copytree(
        REPOSITORY,
        source,
        ignore=shutil.ignore_patterns(".venv", ".git", "build", "*.egg-info", "results", "runs"),
    )
    wheels = tmp_path / "wheels"
    subprocess.run(
        [*PIP, "wheel", "--no-deps", "--no-build-isolation", "-w", wheels, source], check=True
    )
    (built,) = wheels.glob("mybot_arm-*.whl")
    with zipfile.ZipFile(built) as archive:
        top_level = {name.split("/")[0] for name in archive.namelist()}
    # Only the gym id prefix and the project namespace: no generic `agents` or `optimizers`.
    assert top_level - {"mybot_arm-0.1.0.dist-info"} == {"mybot", "mybot_env"}
    shutil.rmtree(source)
    return built


@pytest.fixture(scope="module")
def installed(wheel, tmp_path_factory) -> Path:
    """The wheel installed with pip's --target, without its dependencies."""
    target = tmp_path_factory.mktemp("install") / "site"
    subprocess.run([*PIP, "install", "--no-deps", "--target", target, wheel], check=True)
    return target


def test_wheel_ships_the_model_and_loads_it_elsewhere(installed, tmp_path):
    probe = (
        "import mybot_env, mybot_env.model as m; model = m.load_model(); "
        "import mybot.optimizers.ddp; "
        "print(mybot_env.__file__); print(m.model_path()); print(model.nq)"
    )
    env = {"PYTHONPATH": str(installed), "PATH": "/usr/bin:/bin", "HOME": str(tmp_path)}
    output = subprocess.run(
        [sys.executable, "-c", probe],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split()
    assert output[0].startswith(str(installed))
    assert output[1] == str(installed / "mybot_env" / "assets" / "mybot_arm.xml")
    assert output[2] == "7"
    help_text = subprocess.run(
        [sys.executable, "-m", "mybot.experiments.cli", "--help"],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert "reproduce" in help_text  # the mybot command ships with its subcommands


COMPILE_PROBE = (
    "import numpy as np, mybot_env.numba_cache as c; from mybot_env.kinematics import "
    "ArmKinematics; from mybot_env.model import load_model; "
    "k = ArmKinematics(load_model()); k.trajectory(np.zeros((3, 7)), np.zeros((3, 7))); "
    "print(c.FALLBACK)"
)
"""Imports the package and compiles (or loads) kinematics kernels; prints the fallback."""


def run_read_only(read_only: list[Path], env: dict[str, str], cwd: Path) -> str:
    """Run COMPILE_PROBE with the folders ``read_only`` not writable, even for root.

    Not root: chmod. Root ignores file modes, so a read-only bind mount in a user namespace
    (``unshare``) stands in; the test is skipped where neither is possible.
    """
    python = [sys.executable, "-c", COMPILE_PROBE]
    if os.geteuid() != 0:
        for folder in read_only:
            subprocess.run(["chmod", "-R", "a-w", folder], check=True)
        command = python
    else:
        if shutil.which("unshare") is None:
            pytest.skip("root without unshare: cannot make a folder read-only")
        mounts = " && ".join(
            f"mount --bind '{f}' '{f}' && mount -o remount,bind,ro '{f}'" for f in read_only
        )
        command = ["unshare", "-rm", "sh", "-c", f'{mounts} && exec "$0" "$@"', *python]
        trial = subprocess.run(["unshare", "-rm", "true"], capture_output=True)
        if trial.returncode != 0:
            pytest.skip("no user namespaces here: cannot make a folder read-only as root")
    result = subprocess.run(command, cwd=cwd, env=env, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    return result.stdout.strip()


def test_a_read_only_install_caches_its_kernels_in_the_user_cache(installed, tmp_path):
    home = tmp_path / "home"
    home.mkdir()
    env = {"PYTHONPATH": str(installed), "PATH": "/usr/bin:/bin", "HOME": str(home)}
    env["TMPDIR"] = str(tmp_path)
    assert run_read_only([installed], env, tmp_path) == "None"  # numba's own fallback
    user_cache = home / ".cache" / "numba"
    assert any(user_cache.rglob("kinematics.*.nbi"))
    assert not any(installed.rglob("*.nbi"))


def test_a_read_only_install_with_a_read_only_home_still_imports(installed, tmp_path):
    home, scratch = tmp_path / "home", tmp_path / "scratch"
    home.mkdir()
    scratch.mkdir()
    env = {"PYTHONPATH": str(installed), "PATH": "/usr/bin:/bin", "HOME": str(home)}
    env["TMPDIR"] = str(scratch)
    fallback = Path(run_read_only([installed, home], env, tmp_path))
    assert fallback.parent == scratch and any(fallback.rglob("kinematics.*.nbi"))


@pytest.mark.slow
def test_a_base_install_runs_the_core_verbs_and_names_a_missing_extra(wheel, tmp_path):
    """What CI checks: the wheel and its dependencies, no extras, in a clean virtual
    environment (pip's cache and index as configured, the pinned constraints)."""
    venv = tmp_path / "venv"
    subprocess.run([sys.executable, "-m", "venv", venv], check=True)
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    bin_ = venv / "bin"
    install = [bin_ / "python", "-m", "pip", "--quiet", "install"]
    subprocess.run(
        [*install, "-c", REPOSITORY / "constraints.txt", wheel], env=env, check=True,
        capture_output=True,
    )  # fmt: skip

    def run(*command: str | Path) -> subprocess.CompletedProcess:
        return subprocess.run(command, cwd=tmp_path, env=env, capture_output=True, text=True)

    for verb in ("reference", "ddp"):
        completed = run(bin_ / "mybot", verb, "--out", tmp_path / verb)
        assert completed.returncode == 0, completed.stderr
    assert (tmp_path / "ddp" / "metrics.json").is_file()
    probe = 'import gymnasium as gym, mybot_env; print(gym.make("MyBotArm-v0").spec.id)'
    assert run(bin_ / "python", "-c", probe).stdout == "MyBotArm-v0\n"
    for extra, verb in (("tune", ["tune", "--trials", "1"]), ("rl", ["train", "--algo", "ppo"])):
        completed = run(bin_ / "mybot", *verb, "--out", tmp_path / extra)
        assert completed.returncode == 2
        assert completed.stderr == (
            f"mybot {verb[0]}: error: needs the [{extra}] extra: pip install 'mybot-arm[{extra}]'\n"
        )
