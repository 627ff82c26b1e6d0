"""``mybot compare`` machinery at a budget of seconds: rows, gaps, files and resumption."""

import csv
import json

import pytest
import yaml

from mybot.experiments.comparison import ComparisonPlan, run_comparison

TINY_PPO = {
    "mybot_env:MyBotArm-v0": {
        "policy": "MlpPolicy",
        "n_envs": 1,
        "normalize": False,
        "n_steps": 64,
        "batch_size": 32,
        "n_epochs": 1,
        "policy_kwargs": {"log_std_init": -3.0, "net_arch": [64, 64]},
        "behaviour_cloning": {"epochs": 200, "batch_size": 50, "dagger_iterations": 0},
    }
}


@pytest.fixture(scope="module")
def compared(tmp_path_factory):
    configs = tmp_path_factory.mktemp("configs")
    (configs / "ppo.yml").write_text(yaml.safe_dump(TINY_PPO))
    plan = ComparisonPlan(
        timesteps={"ppo": 64}, warm_starts={"ppo": ("bc",)}, seeds=(0, 1, 2), config_dir=configs
    )
    out = tmp_path_factory.mktemp("compare")
    return out, plan, run_comparison(out, plan, progress=False)


def test_rows_cover_baselines_and_agents(compared):
    _, _, rows = compared
    names = [row.name for row in rows]
    assert names == [
        "reference (computed torque)",
        "DDP open-loop",
        "DDP closed-loop",
        "PPO bc only (before RL)",
        "PPO from scratch",
        "PPO bc + RL",
    ]
    assert all(len(row.per_seed) == (1 if i < 3 else 3) for i, row in enumerate(rows))


def test_gaps_are_measured_against_the_ddp_optimum(compared):
    out, _, rows = compared
    with (out / "comparison.csv").open() as file:
        table = {row["policy"]: row for row in csv.DictReader(file)}
    assert float(table["DDP closed-loop"]["gap_to_ddp_pct"]) == 0.0
    reference_gap = float(table["reference (computed torque)"]["gap_to_ddp_pct"])
    assert reference_gap == pytest.approx(100 * (0.0081917 - 0.0066755) / 0.0066755, rel=1e-3)
    # cloning the expert lands far closer to the optimum than an untrained policy
    cloned = float(table["PPO bc only (before RL)"]["cost_mean"])
    assert 5 * cloned < float(table["PPO from scratch"]["cost_mean"])
    assert (out / "learning_curves.png").stat().st_size > 10_000
    assert "| DDP closed-loop |" in (out / "comparison.md").read_text()


def test_a_second_run_reuses_finished_trainings(compared):
    out, plan, _ = compared
    run_file = out / "runs" / "ppo-none-s0" / "run.json"
    before = run_file.stat().st_mtime_ns
    rows = run_comparison(out, plan, progress=False)
    assert run_file.stat().st_mtime_ns == before
    assert json.loads(run_file.read_text())["status"] == "finished"
    assert len(rows) == 6
