"""benchmarks/bench_peers.py without its peers: one line naming the peers' venv, and a failure."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

REPOSITORY = Path(__file__).resolve().parents[1]


def test_missing_crocoddyl_stops_with_one_line_naming_the_set_up(tmp_path: Path) -> None:
    """With ``crocoddyl`` unimportable (a stand-in module that raises as a missing one does,
    first on the path whatever the venv holds), the script exits non-zero before any work and
    prints exactly one line, which names the peers' venv and their constraints file."""
    (tmp_path / "crocoddyl.py").write_text(
        "raise ModuleNotFoundError(\"No module named 'crocoddyl'\", name='crocoddyl')\n"
    )
    env = {**os.environ, "PYTHONPATH": str(tmp_path)}
    completed = subprocess.run(
        [sys.executable, str(REPOSITORY / "benchmarks" / "bench_peers.py"), "--tasks", "1"],
        capture_output=True,
        text=True,
        env=env,
        cwd=REPOSITORY,
        timeout=60,
    )
    assert completed.returncode == 1
    assert completed.stdout == ""
    lines = completed.stderr.splitlines()
    assert len(lines) == 1, completed.stderr
    assert "crocoddyl is missing" in lines[0]
    assert ".venv-peers" in lines[0] and "benchmarks/peers-constraints.txt" in lines[0]
