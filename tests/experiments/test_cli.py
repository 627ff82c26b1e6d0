"""The ``mybot`` command line and the study scripts: verbs, lazy imports, one-line errors."""

import re
import subprocess
import sys
import tomllib
from importlib import metadata
from pathlib import Path

import numpy as np
import pytest
from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

from mybot.experiments.cli import main
from mybot.experiments.command_line import EXTRAS

ROOT = Path(__file__).resolve().parents[2]
KEPT_VERBS = {"reference", "ddp", "reproduce", "optimum", "viapoint", "benchmark", "evaluate"}
KEPT_VERBS |= {"train", "tune"}  # the verbs that need an extra
STUDIES = (
    "w3_sweep", "compare", "scaling", "scratch", "demonstrations", "robustness", "seed_spread",
)  # fmt: skip
"""The modules of mybot.experiments.studies, none of them a verb of ``mybot`` any more."""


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


def test_help_lists_the_kept_verbs_and_none_of_the_studies():
    completed = subprocess.run(
        [sys.executable, "-m", "mybot.experiments.cli", "--help"], capture_output=True, text=True
    )
    assert completed.returncode == 0
    verbs = set(re.findall(r"^    (\S+)", completed.stdout, flags=re.MULTILINE))
    assert verbs >= KEPT_VERBS
    assert not verbs & {"sweep", "w3_sweep", "compare", "scaling", "scratch", "demos"}


def test_the_command_line_and_the_studies_load_without_the_extras():
    """Parsers and study modules import no optional dependency (those wait for ``run``)."""
    studies = "; ".join(f"import mybot.experiments.studies.{name}" for name in STUDIES)
    probe = (
        f"import sys, mybot.experiments.cli as cli; cli.build_parser(); {studies}; "
        f"print(sorted(m for m in {sorted(EXTRAS)!r} if m in sys.modules))"
    )
    completed = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True)
    assert completed.returncode == 0, completed.stderr
    assert completed.stdout.strip() == "[]"


def test_each_optional_module_is_installed_by_its_extra():
    """EXTRAS against pyproject.toml: the extra exists and requires the module's distribution,
    itself or through one of its own requirements (sqlalchemy through optuna)."""
    extras = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"][
        "optional-dependencies"
    ]
    distributions = metadata.packages_distributions()
    for module, extra in EXTRAS.items():
        direct = {Requirement(line).name for line in extras[extra]}
        reachable = {canonicalize_name(name) for name in direct}
        for name in direct:
            reachable |= {canonicalize_name(Requirement(r).name) for r in metadata.requires(name)}
        assert {canonicalize_name(d) for d in distributions[module]} & reachable, module


def test_a_missing_policy_directory_is_one_line_and_status_2(tmp_path, capsys):
    with pytest.raises(SystemExit) as info:
        main(["benchmark", "--policy", str(tmp_path / "nonexistent"), "--count", "1"])
    assert info.value.code == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert line.startswith("mybot benchmark: error: ") and "nonexistent" in line


def test_a_corrupted_json_file_is_one_line_and_status_2(tmp_path, capsys):
    table = tmp_path / "optimum.json"
    table.write_text('{"format": ')  # cut off mid-write
    with pytest.raises(SystemExit) as info:
        main(["benchmark", "--expert", "open_loop", "--optimum", str(table)])
    assert info.value.code == 2
    (line,) = capsys.readouterr().err.splitlines()
    assert line == (
        f"mybot benchmark: error: --optimum {table}: Expecting value: line 1 column 12 (char 11)"
    )
    assert str(info.value) == line


def test_a_missing_extra_names_it_in_one_line_with_status_2(tmp_path):
    """Optuna and SQLAlchemy made unimportable, as on an install without the tune extra."""
    probe = (
        "import sys; sys.modules.update(optuna=None, sqlalchemy=None); "
        "from mybot.experiments.cli import main; "
        f"sys.exit(main(['tune', '--out', {str(tmp_path / 'tune')!r}, '--trials', '1']))"
    )
    completed = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True)
    assert completed.returncode == 2
    assert completed.stderr == (
        "mybot tune: error: needs the [tune] extra: pip install 'mybot-arm[tune]'\n"
    )
    assert not (tmp_path / "tune").exists()  # stopped before any work


def test_a_study_script_has_its_own_help_and_one_line_errors(tmp_path):
    study = [sys.executable, "-m", "mybot.experiments.studies.w3_sweep"]
    shown = subprocess.run([*study, "--help"], capture_output=True, text=True)
    assert shown.returncode == 0
    assert shown.stdout.startswith("usage: w3_sweep ") and "--scales" in shown.stdout
    failed = subprocess.run(
        [*study, "--out", str(tmp_path), "--scales", "1", "-2"], capture_output=True, text=True
    )
    assert failed.returncode == 2
    assert failed.stderr == "w3_sweep: error: --scales must all be positive, got [1.0, -2.0]\n"
    assert not any(tmp_path.iterdir())
