"""``python -m mybot.experiments.studies.robustness --out OUT``: how the DDP expert and the
learned policy hold up when the simulator is not the robot.

Each reach is played on a perturbed plant (``MyBotArmReach-v1`` with ``plant=``,
:mod:`mybot_env.envs.perturbed_plant`): the reference, the cost and the observation's
kinematics stay nominal, the arm that moves is not. The reaches are reset seeds
``300,000 + k``, k = 0 .. ``--reaches`` - 1 (:data:`FIRST_SEED`), outside every split of
:mod:`mybot.agents.task_splits`: no policy trained or chose anything on them.

## The mismatch at level x

At each level x of ``--levels`` (each in [0, 1)) the plant is :func:`perturbation` (x):

- each link's mass and inertia tensor scaled by 1 + U(-x, x), its CoM moved uniformly in a ball
  of radius 0.02 x m (:data:`COM_OFFSET`);
- joint damping 0.01 x Nm s/rad (:data:`DAMPING`) and Coulomb friction 0.01 x Nm
  (:data:`FRICTION_LOSS`) on every joint;
- at every x > 0 a delay of one step, 10 ms, between the command and the arm
  (:data:`ACTION_DELAY`);
- Gaussian noise of std 0.05 x Nm/s on the applied torque rates (:data:`TORQUE_RATE_NOISE`), and
  on the observation (:data:`OBSERVATION_NOISE`) of std 2.5e-3 x on q (rad) and on the position
  and orientation errors (m, rad), 2.5e-2 x on qdot (rad/s), tau (Nm) and the velocity errors
  (m/s, rad/s).

Level 0 is the nominal arm. The draws follow the reset seed, so every controller meets the same
plant and the same noise on a reach and level, and a reach's plant at two levels is one
perturbation at two sizes (common random numbers).

## The oracle and the scores

A unit of work is one reach at one level. Its oracle is planned once, on the plant itself:
:func:`mybot.planning.plan.plan` on ``plant_model`` from the true start state, knowing the
masses, damping and friction but acting without delay or noise. J_oracle is its planned J
(eq. 7), its own final error that of its plan replayed on the plant without delay and noise.
Each controller plays the reach on the perturbed env through the one rollout loop
(:func:`mybot.agents.learning.rollout.rollout`):

- ``reference``: the reference's torque rates replayed (the zero residual,
  :class:`~mybot.agents.policies.ReferenceReplay`);
- ``open_loop``, ``closed_loop``, ``mpc``: the DDP expert (:class:`~mybot.agents.expert.DDPExpert`)
  planning on the nominal model from what it observes;
- ``learned``: the policy of ``--policy`` (``experiments/policies/reach-best`` by default) on the
  env keywords of its run;
- ``oracle_replay``: the oracle's plan replayed open loop through the delay and the noise (at
  level 0 exactly the oracle).

Per controller and level: the mean and 90th percentile of ratio = J / J_oracle, the success rate
(:func:`mybot.agents.benchmark.is_success`: within 1 cm, or within 1 mm of the oracle's own final
error) and the rate within 1 cm alone, the worst joint-range margin (the least distance of any
joint from its range's end over the episode, rad; negative beyond it) and the compute per
control step (the median over the reaches of each episode's mean time of one ``predict``,
observation normalization included: the DDP expert's plan at its first step and MPC's re-plans
are spread over the steps they serve). With
delay and noise a controller may score a ratio below 1.

## Files

``OUT/units/`` keeps each finished unit (:class:`~mybot.agents.unit_store.ResultStore`), so a
rerun computes only the missing ones (more reaches or levels reuse the rest; other controllers
or another policy need another OUT). ``OUT/robustness.json`` holds the settings, the summary and
every unit, ``OUT/robustness.md`` the table (and the oracles' J, convergence and planning
time per level), ``OUT/robustness.png`` the mean ratio and the success rate against the level,
one line per controller.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

import mybot_env  # noqa: F401  (registers the ids)
from mybot.agents.atomic_files import write_text
from mybot.agents.benchmark import SUCCESS_RADIUS, is_success
from mybot.agents.expert import EXPERT_MODES
from mybot.agents.learning.rollout import Policy, rollout
from mybot.agents.optimum import PlanReplay
from mybot.agents.parallel import LocalPool, default_workers, run_units
from mybot.agents.policies import ExpertPolicy, ReferenceReplay
from mybot.agents.task_splits import TASK_FAMILY_ENV_ID
from mybot.agents.unit_store import ResultStore
from mybot.experiments.command_line import study_main
from mybot.optimizers.ddp import DDPStatus
from mybot.planning.plan import plan
from mybot_env.arm_parameters import JOINT_RANGES
from mybot_env.envs.perturbed_plant import PlantPerturbation

PROG = "robustness"

FIRST_SEED = 300_000
"""Reach k of the study is reset seed FIRST_SEED + k (beyond the test split's 200,999)."""
DEFAULT_LEVELS: tuple[float, ...] = (0.0, 0.05, 0.1, 0.2)

CONTROLLERS: tuple[str, ...] = (
    "reference",
    "open_loop",
    "closed_loop",
    "mpc",
    "learned",
    "oracle_replay",
)
"""Every controller the study can score, in the order of its table."""
REPOSITORY = Path(__file__).resolve().parents[2]
DEFAULT_POLICY = REPOSITORY / "experiments" / "policies" / "reach-best"

COM_OFFSET = 0.02
"""Radius (m) of each link's CoM ball per unit level."""
DAMPING = 0.01
"""Joint damping (Nm s/rad) per unit level, on every joint."""
FRICTION_LOSS = 0.01
"""Coulomb friction (Nm) per unit level, on every joint."""
ACTION_DELAY = 1
"""Steps between a command and the arm at every nonzero level."""
TORQUE_RATE_NOISE = 0.05
"""Std (Nm/s) of the applied torque rates' noise per unit level, on every joint."""
OBSERVATION_NOISE = np.repeat(
    [2.5e-3, 2.5e-2, 2.5e-2, 2.5e-3, 2.5e-3, 2.5e-2, 2.5e-2], [7, 7, 7, 3, 3, 3, 3]
)
"""Std per unit level of the noise on observation entries 0-32: q (rad), qdot (rad/s), tau
(Nm), position and orientation error (m, rad), linear and angular velocity error (m/s, rad/s)."""

CONVERGED = {DDPStatus.CONVERGED_GRADIENT.value, DDPStatus.CONVERGED_EXPECTED_REDUCTION.value}
"""The oracle statuses of a converged plan (the others stopped at the iteration limit or where
no step reduced J, as friction's finite differences may)."""

UNITS_DIR = "units"
JSON_FILE = "robustness.json"
TABLE_FILE = "robustness.md"
PLOT_FILE = "robustness.png"


def reach_seeds(count: int) -> list[int]:
    """The reset seeds of the study's first ``count`` reaches."""
    return [FIRST_SEED + k for k in range(count)]


def perturbation(level: float) -> PlantPerturbation:
    """The plant at mismatch level ``level`` (module docstring)."""
    return PlantPerturbation(
        mass_scale=level,
        inertia_scale=level,
        com_offset=COM_OFFSET * level,
        damping=DAMPING * level,
        frictionloss=FRICTION_LOSS * level,
        action_delay=ACTION_DELAY if level > 0 else 0,
        torque_rate_noise=TORQUE_RATE_NOISE * level,
        observation_noise=tuple((OBSERVATION_NOISE * level).tolist()) if level > 0 else 0.0,
    )


def recipe() -> dict[str, Any]:
    """The mismatch per unit level (the constants above), as JSON data."""
    return {
        "mass_scale": 1.0,
        "inertia_scale": 1.0,
        "com_offset": COM_OFFSET,
        "damping": DAMPING,
        "frictionloss": FRICTION_LOSS,
        "action_delay_above_zero": ACTION_DELAY,
        "torque_rate_noise": TORQUE_RATE_NOISE,
        "observation_noise": OBSERVATION_NOISE.tolist(),
    }


def without_delay_and_noise(plant: PlantPerturbation) -> PlantPerturbation:
    """The same arm (a reset seed draws the same parameters) acting without delay or noise."""
    return replace(plant, action_delay=0, torque_rate_noise=0.0, observation_noise=0.0)


def joint_margin(states: np.ndarray) -> float:
    """The least distance (rad) of any joint of ``states`` (T, >= 7) from its range's ends."""
    q = states[:, : len(JOINT_RANGES)]
    return float(np.min(np.minimum(q - JOINT_RANGES[:, 0], JOINT_RANGES[:, 1] - q)))


class TimedPolicy:
    """``policy`` on ``normalize``-d observations, timing each ``predict`` (SB3's signature)."""

    def __init__(
        self, policy: Policy, normalize: Callable[[np.ndarray], np.ndarray] | None
    ) -> None:
        self.policy = policy
        self.normalize = normalize
        self.seconds: list[float] = []

    def predict(
        self,
        observation: np.ndarray,
        state: Any = None,
        episode_start: np.ndarray | None = None,
        deterministic: bool = True,
    ) -> tuple[np.ndarray, Any]:
        start = time.perf_counter()
        if self.normalize is not None:
            observation = self.normalize(observation)
        action, state = self.policy.predict(observation, state, episode_start, deterministic)
        self.seconds.append(time.perf_counter() - start)
        return action, state


@dataclass(frozen=True)
class Unit:
    """One reach at one level, scored for ``controllers``; ``learned`` builds the learned
    policy (a :class:`~mybot.agents.policies.RunPolicy`) where ``"learned"`` is one of them."""

    seed: int
    level: float
    controllers: tuple[str, ...]
    learned: Any = None

    @property
    def name(self) -> str:
        return f"reach_{self.seed}_level_{self.level!r}"


def _controller(
    name: str, learned: Any, oracle_actions: np.ndarray
) -> tuple[Policy, Callable[[np.ndarray], np.ndarray] | None, dict[str, Any]]:
    """The policy of controller ``name``, its observation normalization and its env keywords."""
    if name == "reference":
        replay = ReferenceReplay()
        return *replay(), replay.env_kwargs()
    if name in EXPERT_MODES:
        return *ExpertPolicy(name)(), {}
    if name == "learned":
        return *learned(), learned.env_kwargs()
    return PlanReplay(oracle_actions), None, {}


def _episode(env: gym.Env, seed: int, policy: TimedPolicy | PlanReplay) -> dict[str, Any]:
    """One rollout's cost, final error and joint margin (x_0 .. x_N)."""
    played = rollout(env, seed, policy)
    states = np.vstack([played.states, env.unwrapped.state])
    return {
        "cost": played.cost,
        "final_error": played.final_position_error,
        "joint_margin": joint_margin(states),
        "diverged": played.diverged,
    }


def score_unit(unit: Unit) -> dict[str, Any]:
    """Plan the oracle of one reach at one level and play each controller on it (module
    docstring): JSON data."""
    started = time.perf_counter()
    plant = perturbation(unit.level)
    envs: dict[str, gym.Env] = {}

    def env_of(kwargs: dict[str, Any]) -> gym.Env:
        key = json.dumps(kwargs, sort_keys=True)
        if key not in envs:
            envs[key] = gym.make(TASK_FAMILY_ENV_ID, plant=plant, **kwargs)
        return envs[key]

    own = gym.make(TASK_FAMILY_ENV_ID, plant=without_delay_and_noise(plant))
    try:
        own.reset(seed=unit.seed)
        arm = own.unwrapped
        planning = time.perf_counter()
        result = plan(
            arm.task, model=arm.plant_model, reference=arm.reference, initial_state=arm.state
        )
        plan_seconds = time.perf_counter() - planning
        actions = arm.action_from_torque_rate(result.U)
        replayed = _episode(own, unit.seed, PlanReplay(actions))
        oracle = {
            "cost": float(result.cost),
            "status": str(result.status.value),
            "iterations": int(result.iterations),
            "plan_seconds": plan_seconds,
            "replayed_cost": replayed["cost"],
            "final_error": replayed["final_error"],
            "joint_margin": replayed["joint_margin"],
        }
        scores = {}
        for name in unit.controllers:
            policy, normalize, kwargs = _controller(name, unit.learned, actions)
            timed = TimedPolicy(policy, normalize)
            episode = _episode(env_of(kwargs), unit.seed, timed)
            scores[name] = {
                **episode,
                "ratio": episode["cost"] / oracle["cost"],
                "success": is_success(episode["final_error"], oracle["final_error"]),
                "success_1cm": bool(episode["final_error"] <= SUCCESS_RADIUS),
                "step_seconds": float(np.mean(timed.seconds)),
            }
    finally:
        own.close()
        for env in envs.values():
            env.close()
    return {
        "seed": unit.seed,
        "level": unit.level,
        "oracle": oracle,
        "controllers": scores,
        "seconds": time.perf_counter() - started,
    }


def summarize(units: Sequence[dict[str, Any]], controllers: Sequence[str]) -> list[dict[str, Any]]:
    """Per controller and level (in the order of ``controllers``, then of the levels): the
    mean and p90 ratio, the success rates, the worst joint margin, the median step compute."""
    levels = sorted({unit["level"] for unit in units})
    rows = []
    for name in controllers:
        for level in levels:
            scores = [unit["controllers"][name] for unit in units if unit["level"] == level]
            ratios = np.array([score["ratio"] for score in scores])
            rows.append(
                {
                    "controller": name,
                    "level": level,
                    "reaches": len(scores),
                    "mean_ratio": float(np.mean(ratios)),
                    "p90_ratio": float(np.quantile(ratios, 0.9)),
                    "success_rate": float(np.mean([score["success"] for score in scores])),
                    "success_rate_1cm": float(np.mean([score["success_1cm"] for score in scores])),
                    "worst_joint_margin": float(min(score["joint_margin"] for score in scores)),
                    "step_seconds": float(np.median([score["step_seconds"] for score in scores])),
                    "diverged": int(sum(score["diverged"] for score in scores)),
                }
            )
    return rows


def table(rows: Sequence[dict[str, Any]], units: Sequence[dict[str, Any]]) -> str:
    """The summary as a markdown table, and one of the oracles per level: their mean J, how
    many converged, their median planning time."""
    lines = [
        "| controller | level | reaches | mean ratio | p90 ratio | success | within 1 cm "
        "| worst joint margin (mrad) | compute per step (ms) |",
        "|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for row in rows:
        lines.append(
            f"| {row['controller']} | {row['level']:g} | {row['reaches']} "
            f"| {row['mean_ratio']:.3f} | {row['p90_ratio']:.3f} "
            f"| {100 * row['success_rate']:.0f} % | {100 * row['success_rate_1cm']:.0f} % "
            f"| {1e3 * row['worst_joint_margin']:.1f} | {1e3 * row['step_seconds']:.3f} |"
        )
    lines += [
        "",
        "| level | oracle mean J | oracles converged | oracle plan time, median (s) |",
        "|---:|---:|---:|---:|",
    ]
    for level in sorted({unit["level"] for unit in units}):
        oracles = [unit["oracle"] for unit in units if unit["level"] == level]
        converged = sum(oracle["status"] in CONVERGED for oracle in oracles)
        lines.append(
            f"| {level:g} | {np.mean([oracle['cost'] for oracle in oracles]):.4g} "
            f"| {converged} of {len(oracles)} "
            f"| {np.median([oracle['plan_seconds'] for oracle in oracles]):.2f} |"
        )
    return "\n".join(lines) + "\n"


def plot(rows: Sequence[dict[str, Any]], path: Path) -> Path:
    """Mean ratio (log) and success rate against the level, one line per controller."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figure, (ratios, success) = plt.subplots(1, 2, figsize=(10, 4))
    names = dict.fromkeys(row["controller"] for row in rows)
    for name, marker in zip(names, "os^vDx*", strict=False):  # lines that coincide stay visible
        mine = [row for row in rows if row["controller"] == name]
        levels = [row["level"] for row in mine]
        style = {"marker": marker, "fillstyle": "none", "label": name}
        ratios.plot(levels, [row["mean_ratio"] for row in mine], **style)
        success.plot(levels, [100 * row["success_rate"] for row in mine], **style)
    ratios.axhline(1.0, color="k", linestyle=":", linewidth=1)
    ratios.set(yscale="log", xlabel="mismatch level x", ylabel="mean J / J_oracle")
    success.set(xlabel="mismatch level x", ylabel="success, %", ylim=(-5, 105))
    ratios.legend(fontsize=8)
    for axes in (ratios, success):
        axes.grid(alpha=0.3)
    figure.tight_layout()
    figure.savefig(path, dpi=120)
    plt.close(figure)
    return path


def run_robustness(
    out: Path,
    reaches: int,
    levels: Sequence[float],
    controllers: Sequence[str],
    policy_dir: Path = DEFAULT_POLICY,
    workers: int = 1,
    progress: bool = True,
) -> dict[str, Any]:
    """Score ``controllers`` on the first ``reaches`` reaches at each of ``levels`` (module
    docstring), resuming from ``out/units``; write the three files and return the JSON data.

    Raises
    ------
    ValueError
        For no reaches, a level outside [0, 1) or given twice, an unknown or repeated
        controller, a policy directory that holds no policy, or an ``out`` whose finished units
        belong to other controllers or another policy.
    """
    if not (isinstance(reaches, int) and reaches >= 1):
        raise ValueError(f"--reaches must be a positive integer, got {reaches!r}")
    if not levels:
        raise ValueError("--levels must name at least one level")
    for level in levels:
        if not (np.isfinite(level) and 0 <= level < 1):
            raise ValueError(
                f"--levels must lie in [0, 1) (a mass scale 1 + U(-x, x) stays positive), "
                f"got {level}"
            )
    if len(set(levels)) != len(levels):
        raise ValueError(f"--levels names a level twice: {list(levels)}")
    unknown = [name for name in controllers if name not in CONTROLLERS]
    if unknown or not controllers or len(set(controllers)) != len(controllers):
        raise ValueError(
            f"--controllers must be distinct names among {', '.join(CONTROLLERS)}, got "
            f"{','.join(controllers) or 'none'}"
        )
    controllers = [name for name in CONTROLLERS if name in controllers]
    learned = None
    identity: dict[str, Any] = {
        "study": PROG,
        "env_id": TASK_FAMILY_ENV_ID,
        "controllers": sorted(controllers),
        "recipe": recipe(),
        "step_seconds": "mean",  # units that kept the median time of a predict do not count
    }
    if "learned" in controllers:
        from mybot.agents.policies import RunPolicy  # the rl extra only when it is needed
        from mybot.agents.training.artifacts import portable

        learned = RunPolicy(policy_dir)
        identity["policy_digest"] = learned.digest()
    store = ResultStore(out / UNITS_DIR, identity)
    units = [
        Unit(seed, float(level), tuple(controllers), learned)
        for level in sorted(levels)
        for seed in reach_seeds(reaches)
    ]
    finished = store.names()
    done = {k: store.read(unit.name) for k, unit in enumerate(units) if unit.name in finished}

    def keep(index: int, result: dict[str, Any]) -> None:
        store.write(units[index].name, result)
        done[index] = result

    run_units(score_unit, units, keep, LocalPool(workers), set(done), progress, "reaches x levels")
    results = [done[k] for k in range(len(units))]
    rows = summarize(results, controllers)
    data = {
        "env_id": TASK_FAMILY_ENV_ID,
        "seeds": reach_seeds(reaches),
        "levels": sorted(float(level) for level in levels),
        "controllers": controllers,
        # relative to the repository when inside it: a record names no machine's path
        "policy": portable(str(policy_dir.resolve()), REPOSITORY) if learned is not None else None,
        "policy_digest": identity.get("policy_digest"),
        "recipe": recipe(),
        "perturbations": {repr(float(x)): asdict(perturbation(x)) for x in sorted(levels)},
        "summary": rows,
        "units": results,
    }
    out.mkdir(parents=True, exist_ok=True)
    write_text(out / JSON_FILE, json.dumps(data, indent=1) + "\n")
    write_text(out / TABLE_FILE, table(rows, results))
    plot(rows, out / PLOT_FILE)
    return data


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, required=True, help="output directory")
    parser.add_argument("--reaches", type=int, default=10, help="reaches (default: 10)")
    parser.add_argument(
        "--levels",
        default=",".join(f"{level:g}" for level in DEFAULT_LEVELS),
        help="comma-separated mismatch levels in [0, 1) (default: %(default)s)",
    )
    parser.add_argument(
        "--controllers",
        default=",".join(CONTROLLERS),
        help="comma-separated controllers (default: %(default)s)",
    )
    parser.add_argument(
        "--policy",
        type=Path,
        default=DEFAULT_POLICY,
        help="the learned controller's policy directory (default: experiments/policies/reach-best)",
    )
    parser.add_argument("--workers", type=int, default=default_workers(), help="local processes")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def _levels(text: str) -> list[float]:
    try:
        return [float(part) for part in text.split(",")]
    except ValueError as error:
        raise ValueError(
            f"--levels must be comma-separated numbers, e.g. 0,0.05,0.1, got {text!r}"
        ) from error


def run(args: argparse.Namespace) -> int:
    if args.workers < 1:
        raise ValueError(f"--workers must be at least 1, got {args.workers}")
    started = time.perf_counter()
    controllers = [name.strip() for name in args.controllers.split(",") if name.strip()]
    run_robustness(
        args.out,
        args.reaches,
        _levels(args.levels),
        controllers,
        args.policy,
        args.workers,
        not args.no_progress,
    )
    print((args.out / TABLE_FILE).read_text(), end="")
    print(f"wrote {args.out} in {time.perf_counter() - started:.0f} s")
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``python -m mybot.experiments.studies.robustness``."""
    return study_main(PROG, __doc__, add_arguments, run, argv)


if __name__ == "__main__":
    sys.exit(main())
