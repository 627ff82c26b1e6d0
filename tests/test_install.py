"""A plain (non-editable) install ships the MJCF: the model loads from any working directory."""

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

REPOSITORY = Path(__file__).resolve().parent.parent


def test_wheel_ships_the_model_and_loads_it_elsewhere(tmp_path):
    source = tmp_path / "source"
    shutil.copytree(
        REPOSITORY,
        source,
        ignore=shutil.ignore_patterns(".venv", ".git", "build", "*.egg-info", "results", "runs"),
    )
    wheels, target = tmp_path / "wheels", tmp_path / "site"
    pip = [sys.executable, "-m", "pip", "--quiet"]
    subprocess.run(
        [*pip, "wheel", "--no-deps", "--no-build-isolation", "-w", wheels, source], check=True
    )
    (wheel,) = wheels.glob("mybot_arm-*.whl")
    with zipfile.ZipFile(wheel) as archive:
        top_level = {name.split("/")[0] for name in archive.namelist()}
    # Only the gym id prefix and the project namespace: no generic `agents` or `optimizers`.
    assert top_level - {"mybot_arm-0.1.0.dist-info"} == {"mybot", "mybot_env"}
    subprocess.run([*pip, "install", "--no-deps", "--target", target, wheel], check=True)
    shutil.rmtree(source)  # nothing may come from the source tree

    probe = (
        "import mybot_env, mybot_env.model as m; model = m.load_model(); "
        "import mybot.optimizers.ddp; "
        "print(mybot_env.__file__); print(m.model_path()); print(model.nq)"
    )
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    output = subprocess.run(
        [sys.executable, "-c", probe],
        cwd=elsewhere,
        env={"PYTHONPATH": str(target), "PATH": "/usr/bin:/bin"},
        capture_output=True,
        text=True,
        check=True,
    ).stdout.split()
    assert output[0].startswith(str(target))
    assert output[1] == str(target / "mybot_env" / "assets" / "mybot_arm.xml")
    assert output[2] == "7"
    help_text = subprocess.run(
        [sys.executable, "-m", "mybot.experiments.cli", "--help"],
        cwd=elsewhere,
        env={"PYTHONPATH": str(target), "PATH": "/usr/bin:/bin"},
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert "reproduce" in help_text  # the mybot command ships with its subcommands
