"""Learned versus optimal: SB3 agents, from scratch and warm-started, against the DDP expert.

:func:`run_comparison` trains every (algorithm, warm start, seed) of a :class:`ComparisonPlan`
on the paper task, evaluates each agent and the baselines (the computed-torque reference,
the DDP expert open- and closed-loop, behaviour cloning alone) on the same environment, and
writes ``comparison.md``, ``comparison.csv``, ``comparison.json`` and
``learning_curves.png``. Each training lives in ``OUT/runs/ALGO-WARMSTART-sSEED``; a finished
run is reused and an interrupted one resumed, so stopping the comparison loses nothing.

The trainings are independent work units (:mod:`mybot.agents.parallel`): on a local pool each
trains in its run directory; on a Ray cluster each trains in a temporary directory of its
worker, from the demonstrations (and any interrupted run) that travel with the unit, and the
run's files come back to this process, which writes them into ``OUT/runs``.
"""

from __future__ import annotations

import csv
import json
import tempfile
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from importlib.resources import files
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from matplotlib.figure import Figure
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecNormalize

import mybot_env  # noqa: F401  (registers the env ids)
from mybot.agents.collection import collect_demonstrations
from mybot.agents.evaluation import EvaluationResult, evaluate_policy_cost
from mybot.agents.expert import DDPExpert
from mybot.agents.parallel import Backend, as_backend, run_units
from mybot.agents.shipped_files import Files, read_files, replace_directory, write_files
from mybot.agents.training.artifacts import CHECKPOINT_DIR, REPLAY_BUFFER_FILE, RUN_FILE, RunRecord
from mybot.agents.training.hyperparameters import load_hyperparameters
from mybot.agents.training.loading import TrainedAgent, load_trained
from mybot.agents.training.trainer import TrainingConfig, resume_training, train

WARM_START_EVALUATION = "warm_start_evaluation.json"

PAPER_ENV = "mybot_env:MyBotArm-v0"
METRICS = ("cost", "torque_rate_cost", "torque_change", "final_position_error")
METRIC_TITLES = {
    "cost": "J",
    "torque_rate_cost": "W3 term",
    "torque_change": "torque change [N m]",
    "final_position_error": "final error [m]",
}


@dataclass(frozen=True)
class ComparisonPlan:
    """What to train and how to measure it.

    ``timesteps`` maps each algorithm to its agent-step budget; ``warm_starts`` maps each
    algorithm to the warm starts to compare with ``"none"`` (replay seeding exists only for
    SAC and TD3). ``eval_seeds`` are the env seeds of the evaluation episodes.
    """

    timesteps: dict[str, int] = field(
        default_factory=lambda: {"ppo": 50_000, "sac": 20_000, "td3": 20_000}
    )
    warm_starts: dict[str, tuple[str, ...]] = field(
        default_factory=lambda: {"ppo": ("bc",), "sac": ("bc+demos",), "td3": ("bc+demos",)}
    )
    seeds: tuple[int, ...] = (0, 1, 2)
    eval_seeds: tuple[int, ...] = (100,)
    demo_episodes: int = 1
    env_id: str = PAPER_ENV
    config_dir: Path | None = None
    """Folder of ALGO.yml hyperparameter files; the packaged experiments/configs by default."""

    def runs(self) -> list[tuple[str, str, int]]:
        return [
            (algo, warm, seed)
            for algo in self.timesteps
            for warm in ("none", *self.warm_starts.get(algo, ()))
            for seed in self.seeds
        ]


@dataclass
class Row:
    """One line of the table: a policy family and, per training seed, its mean metrics."""

    name: str
    per_seed: list[dict[str, float]]
    env_steps: int | None = None
    wall_time_s: float | None = None

    @classmethod
    def of(cls, name: str, evaluations: Sequence[EvaluationResult], **kwargs: Any) -> Row:
        return cls(name, [{m: e.mean(m) for m in METRICS} for e in evaluations], **kwargs)

    def values(self, metric: str) -> np.ndarray:
        return np.array([seed[metric] for seed in self.per_seed])


class EvaluateWarmStart(BaseCallback):
    """Evaluates the agent as the warm start left it, before any RL update (the "BC" row),
    and stores the per-metric means in the run directory."""

    def __init__(self, path: Path, env_id: str, seeds: Sequence[int]) -> None:
        super().__init__()
        self.path, self.env_id, self.seeds = path, env_id, list(seeds)

    def _on_training_start(self) -> None:
        env = self.training_env
        agent = TrainedAgent(self.model, env if isinstance(env, VecNormalize) else None)
        result = evaluate_policy_cost(agent, self.env_id, self.seeds)
        self.path.write_text(json.dumps({m: result.mean(m) for m in METRICS}, indent=2) + "\n")

    def _on_step(self) -> bool:
        return True


class ReplayPolicy:
    """Plays fixed torque rates (N, 7) open loop, indexed by the observed phase: the reference."""

    def __init__(self, env: gym.Env, torque_rates: np.ndarray) -> None:
        unwrapped = env.unwrapped
        self.actions = unwrapped.action_from_torque_rate(torque_rates)
        self.horizon = len(torque_rates)
        self.phase_index = 33  # OBSERVATION_LAYOUT["phase"]

    def predict(self, observation, state=None, episode_start=None, deterministic=True):
        observation = np.atleast_2d(observation)
        steps = np.rint(observation[:, self.phase_index] * self.horizon).astype(int)
        actions = self.actions[np.minimum(steps, self.horizon - 1)]
        return (actions if len(actions) > 1 else actions[0]), state


def run_comparison(
    out: Path, plan: ComparisonPlan, progress: bool = True, backend: Backend | int = 1
) -> list[Row]:
    """Train, evaluate and report (see the module docstring); returns the table's rows.

    ``backend`` runs the trainings (and the demonstrations): a :class:`~mybot.agents.
    parallel.Backend`, or a number of local processes (1: this process)."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    env = gym.make(plan.env_id)
    env.reset(seed=0)

    def evaluate(policy: Any) -> EvaluationResult:
        return evaluate_policy_cost(policy, plan.env_id, list(plan.eval_seeds))

    reference_policy = ReplayPolicy(env, env.unwrapped.reference.actions)
    rows = [
        Row.of("reference (computed torque)", [evaluate(reference_policy)]),
        Row.of("DDP open-loop", [evaluate(DDPExpert(plan.env_id, mode="open_loop"))]),
        Row.of("DDP closed-loop", [evaluate(DDPExpert(plan.env_id, mode="closed_loop"))]),
    ]
    demos = out / "demos"
    backend = as_backend(backend)
    with backend:
        collect_demonstrations(
            plan.env_id, plan.demo_episodes, demos, progress=progress, backend=backend
        )
        trained = _train_all(out / "runs", plan, demos, backend, progress)

    for (algo, warm), dirs in trained.items():
        if warm == "none":
            continue
        warm_starts = [json.loads((d / WARM_START_EVALUATION).read_text()) for d in dirs]
        rows.append(Row(f"{algo.upper()} {warm} only (before RL)", warm_starts, 0))
    for (algo, warm), dirs in trained.items():
        name = f"{algo.upper()} " + ("from scratch" if warm == "none" else f"{warm} + RL")
        evaluations = [evaluate(load_trained(d)) for d in dirs]
        wall = sum(RunRecord.read(d).wall_time_s for d in dirs)
        rows.append(Row.of(name, evaluations, env_steps=plan.timesteps[algo], wall_time_s=wall))

    write_report(rows, trained, plan, out)
    return rows


@dataclass(frozen=True)
class TrainingUnit:
    """One training of a comparison, as a work unit.

    ``run_dir`` is where it trains when the worker sees the driver's filesystem; otherwise
    (None) it trains in a temporary directory, from ``run_files`` (an interrupted run, or
    nothing) and ``demo_files``, and returns the run's files.
    """

    algo: str
    warm: str
    seed: int
    plan: ComparisonPlan
    hyperparameters: dict[str, Any]
    config_file: str
    demos: str
    run_dir: str | None
    run_files: Files
    demo_files: Files
    threads: int | None
    progress: bool


def train_unit(unit: TrainingUnit) -> Files:
    """Train (or resume) one run; returns its files, or nothing where it trained in
    ``unit.run_dir`` (run in a worker)."""
    if unit.threads is not None:
        import torch

        torch.set_num_threads(unit.threads)
    if unit.run_dir is not None:
        _train_or_resume(Path(unit.run_dir), unit, Path(unit.demos))
        return {}
    with tempfile.TemporaryDirectory(prefix="mybot-training-") as scratch:
        run_dir = write_files(unit.run_files, Path(scratch) / "run")
        demos = write_files(unit.demo_files, Path(scratch) / "demos")
        _train_or_resume(run_dir, unit, demos)
        record = RunRecord.read(run_dir)
        record.demos = unit.demos if record.demos is not None else None  # the driver's path
        record.write(run_dir)
        run_files = read_files(run_dir)
        if record.status == "finished":  # never resumed: its replay buffer need not travel
            run_files.pop(f"{CHECKPOINT_DIR}/{REPLAY_BUFFER_FILE}", None)
        return run_files


def _train_all(
    runs: Path, plan: ComparisonPlan, demos: Path, backend: Backend, progress: bool
) -> dict[tuple[str, str], list[Path]]:
    """Every run of ``plan`` under ``runs``, skipping the finished ones."""
    configs = plan.config_dir or Path(str(files("mybot.experiments") / "configs"))
    local = backend.shares_filesystem
    demo_files = {} if local else read_files(demos)
    trained: dict[tuple[str, str], list[Path]] = {}
    units: list[TrainingUnit] = []
    directories: list[Path] = []
    finished: set[int] = set()
    for algo, warm, seed in plan.runs():
        run_dir = runs / f"{algo}-{warm}-s{seed}"
        trained.setdefault((algo, warm), []).append(run_dir)
        directories.append(run_dir)
        if (run_dir / RUN_FILE).exists() and RunRecord.read(run_dir).status == "finished":
            finished.add(len(units))
        config_file = Path(configs) / f"{algo}.yml"
        hyperparameters = load_hyperparameters(config_file, algo, plan.env_id)
        units.append(
            TrainingUnit(
                algo, warm, seed, plan, hyperparameters, str(config_file), str(demos),
                str(run_dir) if local else None,
                {} if local or len(units) in finished else read_files(run_dir),
                demo_files if warm != "none" else {},
                None if backend.slots == 1 else 1,
                progress and backend.slots == 1,
            )
        )  # fmt: skip

    def write(index: int, run_files: Files) -> None:
        if run_files:
            replace_directory(run_files, directories[index])

    run_units(train_unit, units, write, backend, finished, progress, "trainings")
    return trained


def _train_or_resume(run_dir: Path, unit: TrainingUnit, demos: Path) -> None:
    if (run_dir / RUN_FILE).exists():
        if RunRecord.read(run_dir).status != "finished":
            resume_training(run_dir, progress=unit.progress)
        return
    plan = unit.plan
    callbacks = [EvaluateWarmStart(run_dir / WARM_START_EVALUATION, plan.env_id, plan.eval_seeds)]
    train(
        TrainingConfig(
            algo=unit.algo,
            env_id=plan.env_id,
            out=run_dir,
            hyperparameters=unit.hyperparameters,
            total_timesteps=plan.timesteps[unit.algo],
            seed=unit.seed,
            warm_start=unit.warm,
            demos=demos if unit.warm != "none" else None,
            progress=unit.progress,
            config_file=Path(unit.config_file),
        ),
        callbacks=callbacks,
    )


def write_report(
    rows: list[Row], trained: dict[tuple[str, str], list[Path]], plan: ComparisonPlan, out: Path
) -> None:
    """comparison.md / .csv / .json and learning_curves.png."""
    optimum = float(np.mean(next(r for r in rows if r.name == "DDP closed-loop").values("cost")))
    header = ["policy"]
    for metric in METRICS:
        header += [f"{metric}_mean", f"{metric}_std"]
    header += ["gap_to_ddp_pct", "seeds", "env_steps", "wall_time_s"]
    table = []
    for row in rows:
        line: list[Any] = [row.name]
        for metric in METRICS:
            values = row.values(metric)
            line += [float(values.mean()), float(values.std())]
        gap = 100.0 * (line[1] - optimum) / optimum
        line += [gap, len(row.per_seed), row.env_steps, row.wall_time_s]
        table.append(line)
    with (out / "comparison.csv").open("w", newline="") as file:
        writer = csv.writer(file)
        writer.writerow(header)
        writer.writerows(table)
    md = [
        "| policy | "
        + " | ".join(METRIC_TITLES[m] for m in METRICS)
        + " | gap to DDP [%] | seeds |",
        "|---" * (len(METRICS) + 3) + "|",
    ]
    for line in table:
        cells = [f"{line[1 + 2 * k]:.4g} ± {line[2 + 2 * k]:.2g}" for k in range(len(METRICS))]
        md.append(f"| {line[0]} | " + " | ".join(cells) + f" | {line[-4]:+.1f} | {line[-3]} |")
    (out / "comparison.md").write_text("\n".join(md) + "\n")
    (out / "comparison.json").write_text(
        json.dumps({"plan": asdict(plan), "header": header, "rows": table}, indent=2, default=str)
        + "\n"
    )
    plot_learning_curves(trained, optimum, out / "learning_curves.png")


def plot_learning_curves(
    trained: dict[tuple[str, str], list[Path]], optimum: float, path: Path
) -> None:
    """Evaluation J over agent steps, mean and range over seeds, with the DDP optimum."""
    figure = Figure(figsize=(8, 5))
    axes = figure.subplots()
    for index, ((algo, warm), dirs) in enumerate(trained.items()):
        curves = []
        for run_dir in dirs:
            log = run_dir / "eval" / "evaluations.npz"
            if log.exists():
                with np.load(log, allow_pickle=False) as data:
                    curves.append((data["timesteps"], -data["results"].mean(axis=1)))
        if not curves:
            continue
        length = min(len(c[0]) for c in curves)
        steps = curves[0][0][:length]
        costs = np.array([c[1][:length] for c in curves])
        label = f"{algo.upper()} {'scratch' if warm == 'none' else warm}"
        color = f"C{index}"
        axes.plot(steps, costs.mean(axis=0), "o-", color=color, label=label, markersize=3)
        axes.fill_between(steps, costs.min(axis=0), costs.max(axis=0), color=color, alpha=0.15)
    axes.axhline(optimum, color="k", linestyle="--", label=f"DDP optimum J = {optimum:.5f}")
    axes.set(xlabel="agent steps", ylabel="evaluation cost J (eq. 7)", yscale="log")
    axes.set_title("Learning curves on MyBotArm-v0 (mean and range over seeds)")
    axes.grid(alpha=0.3, which="both")
    axes.legend(fontsize=8)
    figure.tight_layout()
    figure.savefig(path, dpi=110)
