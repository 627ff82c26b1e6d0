"""The ``mybot`` command line."""

import subprocess
import sys

import numpy as np
import pytest

from mybot.experiments.cli import main


def test_reference_command_writes_the_documented_arrays(tmp_path, capsys):
    assert main(["reference", "--out", str(tmp_path)]) == 0
    with np.load(tmp_path / "reference.npz", allow_pickle=False) as data:
        shapes = {name: data[name].shape for name in data.files}
    assert shapes == {
        "states": (201, 21),
        "actions": (200, 7),
        "poses": (201, 6),
        "pose_velocities": (201, 6),
        "times": (201,),
    }
    assert "final end-effector position error" in capsys.readouterr().out


def test_unknown_subcommand_is_an_argparse_error():
    with pytest.raises(SystemExit) as info:
        main(["no-such-command"])
    assert info.value.code == 2


def test_console_script_is_installed():
    completed = subprocess.run(
        [sys.executable, "-m", "mybot.experiments.cli", "--help"], capture_output=True, text=True
    )
    assert completed.returncode == 0 and "reference" in completed.stdout


def test_the_command_line_loads_without_the_rl_stack():
    """The core install has no stable-baselines3 or torch (they are the ``rl`` extra)."""
    probe = (
        "import sys, experiments.cli; "
        "print(sorted(m for m in ('torch', 'stable_baselines3') if m in sys.modules))"
    )
    completed = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True)
    assert completed.returncode == 0 and completed.stdout.strip() == "[]"
