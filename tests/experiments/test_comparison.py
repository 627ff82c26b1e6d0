"""The compare study's machinery at a budget of seconds: rows, gaps, files and resumption."""

import csv
import json

import gymnasium as gym
import pytest
import yaml

import mybot_env  # noqa: F401  (registers the env ids)
from mybot.experiments.studies.comparison import ComparisonPlan, run_comparison
from mybot.planning.plan import plan as ddp_plan
from mybot_env.cost import trajectory_cost

TINY_PPO = {
    "MyBotArm-v0": {
        "policy": "MlpPolicy",
        "n_envs": 1,
        "normalize": False,
        "n_steps": 64,
        "batch_size": 32,
        "n_epochs": 1,
        "policy_kwargs": {"log_std_init": -3.0, "net_arch": [64, 64]},
    },
    "mybot": {
        "MyBotArm-v0": {
            "behaviour_cloning": {"epochs": 200, "batch_size": 50, "dagger_iterations": 0}
        }
    },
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


def optimal_cost_by_rollout(env_id: str, seed: int) -> float:
    """J of the DDP plan's torque rates played open loop through env.step: minus the return."""
    env = gym.make(env_id)
    env.reset(seed=seed)
    episode_return = sum(
        env.step(env.unwrapped.action_from_torque_rate(u))[1] for u in ddp_plan(preset="default").U
    )
    return -float(episode_return)


def test_gaps_are_measured_against_the_ddp_optimum(compared):
    out, comparison_plan, rows = compared
    with (out / "comparison.csv").open() as file:
        table = {row["policy"]: row for row in csv.DictReader(file)}
    optimum = optimal_cost_by_rollout(comparison_plan.env_id, comparison_plan.eval_seeds[0])
    # the DDP rows' J is the plan's, measured independently of the comparison's evaluation
    for name in ("DDP open-loop", "DDP closed-loop"):
        assert float(table[name]["cost_mean"]) == pytest.approx(optimum, rel=1e-9)
    # every row's gap is its J relative to that optimum
    for name, line in table.items():
        expected = 100 * (float(line["cost_mean"]) - optimum) / optimum
        assert float(line["gap_to_ddp_pct"]) == pytest.approx(expected, rel=1e-6, abs=1e-6), name
    # the reference row's J is eq. (7) of the reference itself, recomputed from its states
    env = gym.make(comparison_plan.env_id).unwrapped
    env.reset(seed=comparison_plan.eval_seeds[0])
    reference = env.reference
    reference_cost = trajectory_cost(
        env.cost, env.kinematics, reference.states, reference.actions
    ).total
    reference_row = table["reference (computed torque)"]
    assert float(reference_row["cost_mean"]) == pytest.approx(reference_cost, rel=1e-9)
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
