"""A learning recipe: the stages of one reach policy, in a YAML file, and the run that follows it.

A recipe (:class:`Recipe`, read by :func:`load_recipe`) names, in order:

1. ``distill``: plan ``reaches`` train reaches (the DDP plans and their stabilized gains,
   :mod:`mybot.agents.learning.labelers`) and distill them: DART rollouts of the plans' law at
   each ``noise`` level, then ``dagger_rounds`` DAgger rounds with plan labels
   (:func:`~mybot.agents.learning.dagger.distill_rounds`);
2. ``fresh`` (optional): DAgger on the next ``reaches`` unused train reaches, labelled by the
   DDP-MPC expert at the learner's own states, anchored by the distillation's data
   (:func:`~mybot.agents.learning.dagger.fresh_rounds`);
3. ``members``: how many networks run stages 1-2, each from its own seed (``seed`` + k);
   more than one are combined into one ensemble acting with their mean residual;
4. ``hard`` (optional): screen the (ensemble) policy on the next ``screen`` unused train
   reaches; DAgger with MPC labels on the ``hard`` ones where it met a joint range, anchored by
   the policy's own labels on ``anchors`` others (:func:`~mybot.agents.learning.dagger.
   hard_rounds`);
5. the validation benchmark on the first ``validation_reaches`` validation reaches
   (:func:`~mybot.agents.benchmark.benchmark_policy`), the only split any stage or choice reads
   besides train;
6. the test benchmark on the first ``test_reaches`` test reaches (default: all 1,000; 0: none),
   scored once, after the policy is saved and validated, by :func:`score_test`, a separate
   final step that takes the finished policy directory alone, so that nothing the run learns
   or chooses can depend on it. ``OUT/scores.md`` (:func:`scores_table`) and
   ``OUT/scores.json`` put the validation and test rows side by side.

What every network of the run learns, beside ``hidden`` (its MLP's layer widths) and
``residual_scale`` (Nm/s of a unit action):

- ``inputs``: the parts of the observation its MLP sees (names of :func:`observation_parts`),
  default all of them. A hundred reaches tell how the optimum's residual depends on the
  phase and the reference's torque rate u*_i, not how it depends on the task's poses, which
  the MLP then does better not to see;
- ``feedback``: the linear part K (x - x*) of the network (true, the default) or none (false:
  K = 0, the residual is the MLP's alone);
- ``label_from_phase``: every collected label at a phase i/N below it is 0 (the reference's
  own action), so the network learns the expert's residual only from that phase on and
  replays the reference before it (default 0: everywhere). The optimum's residual at the end
  of a reach (where it lets the torque settle) is common to the reaches, while the one before
  is the task's own, which a net of few reaches gets wrong enough to miss the target.

:func:`run_recipe` follows it into an output directory. Every finished unit (a block of plans,
a round's data set, a round's fitted weights, the screening, the saved policy, each scored
validation and test reach) is written atomically and skipped when the same recipe runs again in
the same directory, so an interrupted run resumes with nothing lost and ends where an
uninterrupted one would; a directory of another recipe is refused. The rollouts and plans run
as units on a local pool or a Ray cluster (:mod:`mybot.agents.parallel`).
"""

from __future__ import annotations

import os
import shutil
import types
import typing
from dataclasses import MISSING, asdict, dataclass, fields
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import yaml

from mybot.agents.benchmark import BenchmarkResult, benchmark_policy
from mybot.agents.collection import package_versions
from mybot.agents.learning.dagger import (
    Workspace,
    anchor_samples,
    dagger,
    distill_rounds,
    fresh_rounds,
    hard_rounds,
    screen,
)
from mybot.agents.learning.dataset import DatasetStore, Samples, aggregate
from mybot.agents.learning.labelers import ExpertPlan, load_or_plan
from mybot.agents.learning.learner import combine, members, new_network, randomness
from mybot.agents.learning.policy import ResidualEnsemble, ResidualNetwork, save_policy
from mybot.agents.learning.scores import score_test, write_scores
from mybot.agents.learning.tasks import (
    TrainReaches,
    anchor_reaches,
    hard_reaches,
    validation_reaches,
)
from mybot.agents.parallel import Backend, as_backend
from mybot.agents.policies import RunPolicy
from mybot.agents.task_splits import SPLITS
from mybot.agents.training.artifacts import RUN_FILE, git_commit
from mybot_env.envs.arguments import OBSERVATION_LAYOUT
from mybot_env.envs.reference_residual import (
    DEFAULT_RESIDUAL_SCALE,
    JOINT_RANGE_DISTANCES,
    REFERENCE_TORQUE_RATE,
    STATE_ERROR,
    residual_observation_dim,
)
from mybot_env.model import CONTROL_DIM

RECIPE_FILE = "recipe.yml"
VALIDATION_DIR = "validation"
TEST_SPLIT_SIZE = len(SPLITS["test"])
"""How many reaches the test split holds (``test_reaches`` at most)."""
SCREENING = "screening"
"""The hard stage's screening unit: the anchors' states and labels, the hard reaches."""

DISTILL_STREAM, FRESH_STREAM, SCREEN_STREAM, HARD_STREAM = range(4)
"""Each stage's place in the random streams of a member (:func:`~mybot.agents.learning.
learner.randomness`)."""


@dataclass(frozen=True)
class DistillStage:
    """``distill``: plans of the first ``reaches`` train reaches, DART at ``noise`` (Nm/s),
    ``epochs`` at ``learning_rate``, then ``dagger_rounds`` rounds with the expert acting with
    probability ``dagger_beta ** k``, ``dagger_epochs`` at ``dagger_learning_rate`` each."""

    SECTION: ClassVar[str] = "distill"
    reaches: int
    noise: tuple[float, ...] = (0.0, 1.0, 3.0)
    epochs: int = 25
    learning_rate: float = 1e-3
    dagger_rounds: int = 2
    dagger_beta: float = 0.5
    dagger_epochs: int = 8
    dagger_learning_rate: float = 3e-4

    def __post_init__(self) -> None:
        _at_least(self, "reaches", 1)
        _noise_levels(self, "noise", empty=False)
        _at_least(self, "epochs", 1)
        _at_least(self, "dagger_rounds", 0)
        _at_least(self, "dagger_epochs", 1)
        _positive(self, "learning_rate")
        _positive(self, "dagger_learning_rate")
        if not 0.0 <= self.dagger_beta < 1.0:
            raise ValueError(f"distill.dagger_beta must lie in [0, 1), got {self.dagger_beta}")


@dataclass(frozen=True)
class FreshStage:
    """``fresh``: DAgger on the next ``reaches`` train reaches in ``rounds`` blocks, DART at
    ``noise`` and MPC labels on the learner's rollouts, ``epochs`` at ``learning_rate``."""

    SECTION: ClassVar[str] = "fresh"
    reaches: int
    rounds: int = 2
    noise: tuple[float, ...] = (0.0, 1.0)
    epochs: int = 8
    learning_rate: float = 3e-4

    def __post_init__(self) -> None:
        _at_least(self, "rounds", 1)
        _at_least(self, "reaches", self.rounds)
        _noise_levels(self, "noise", empty=True)
        _at_least(self, "epochs", 1)
        _positive(self, "learning_rate")


@dataclass(frozen=True)
class HardStage:
    """``hard``: screen the next ``screen`` train reaches, DAgger on at most ``hard`` of them
    where the policy met a joint range, anchored on ``anchors`` others; ``rounds`` rounds of
    ``epochs`` at ``learning_rate``."""

    SECTION: ClassVar[str] = "hard"
    screen: int = 1600
    hard: int = 100
    anchors: int = 1500
    rounds: int = 3
    epochs: int = 6
    learning_rate: float = 1e-4

    def __post_init__(self) -> None:
        _at_least(self, "screen", 1)
        _at_least(self, "hard", 1)
        _at_least(self, "anchors", 0)
        _at_least(self, "rounds", 1)
        _at_least(self, "epochs", 1)
        _positive(self, "learning_rate")
        if self.hard + self.anchors > self.screen:
            raise ValueError(
                f"hard.hard + hard.anchors ({self.hard} + {self.anchors}) exceed the "
                f"{self.screen} screened reaches (hard.screen): screen more or take fewer"
            )


@dataclass(frozen=True)
class Recipe:
    """A learning run's stages and settings (module docstring)."""

    SECTION: ClassVar[str] = ""
    distill: DistillStage
    fresh: FreshStage | None = None
    hard: HardStage | None = None
    members: int = 1
    seed: int = 0
    hidden: tuple[int, ...] = (256, 256)
    residual_scale: float = DEFAULT_RESIDUAL_SCALE
    joint_range_observation: bool = False
    inputs: tuple[str, ...] | None = None
    feedback: bool = True
    label_from_phase: float = 0.0
    batch_size: int = 256
    validation_reaches: int = 200
    test_reaches: int = TEST_SPLIT_SIZE

    def __post_init__(self) -> None:
        _at_least(self, "members", 1)
        _at_least(self, "seed", 0)
        _at_least(self, "batch_size", 1)
        _at_least(self, "validation_reaches", 0)
        if not 0 <= self.test_reaches <= TEST_SPLIT_SIZE:
            raise ValueError(
                f"test_reaches must be between 0 (no test benchmark) and {TEST_SPLIT_SIZE} (the "
                f"whole test split), got {self.test_reaches}"
            )
        _positive(self, "residual_scale")
        if any(width < 1 for width in self.hidden):
            raise ValueError(
                f"hidden must be layer widths >= 1 (none: an MLP of one linear layer), got "
                f"{list(self.hidden)}"
            )
        if not 0.0 <= self.label_from_phase < 1.0:
            raise ValueError(
                f"label_from_phase must lie in [0, 1) (a phase i/N), got {self.label_from_phase}"
            )
        if self.inputs is not None:
            parts = observation_parts(self.joint_range_observation)
            unknown = [name for name in self.inputs if name not in parts]
            if not self.inputs or unknown or len(set(self.inputs)) < len(self.inputs):
                raise ValueError(
                    f"inputs must be distinct parts of the observation, one or more of "
                    f"{', '.join(parts)}; got {list(self.inputs)}"
                )

    @property
    def env_kwargs(self) -> dict[str, Any]:
        """``gym.make`` keywords of the env the policy acts in (the joint-range keyword only
        where it is set)."""
        kwargs: dict[str, Any] = {"reference_residual": True, "residual_scale": self.residual_scale}
        if self.joint_range_observation:
            kwargs["joint_range_observation"] = True
        return kwargs

    @property
    def observation_dim(self) -> int:
        return residual_observation_dim(self.joint_range_observation)

    @property
    def seen(self) -> tuple[bool, ...] | None:
        """The mask of the observation entries the MLP sees (None: all), of ``inputs``."""
        if self.inputs is None:
            return None
        seen = np.zeros(self.observation_dim, dtype=bool)
        parts = observation_parts(self.joint_range_observation)
        for name in self.inputs:
            seen[parts[name]] = True
        return tuple(bool(entry) for entry in seen)

    def workspace(
        self,
        directory: Path,
        plans: dict[int, ExpertPlan],
        seed: int,
        backend: Backend,
        progress: bool,
    ) -> Workspace:
        """The :class:`~mybot.agents.learning.dagger.Workspace` of a network of this run."""
        return Workspace(
            directory, self.env_kwargs, plans, seed, backend, progress,
            self.label_from_phase, self.feedback, self.seen,
        )  # fmt: skip

    @property
    def member_seeds(self) -> list[int]:
        return [self.seed + k for k in range(self.members)]


def observation_parts(joint_range_observation: bool = False) -> dict[str, slice]:
    """The named parts of the reference-residual env's observation (``inputs``)."""
    parts = {
        **OBSERVATION_LAYOUT,
        "state_error": STATE_ERROR,
        "reference_torque_rate": REFERENCE_TORQUE_RATE,
    }
    if joint_range_observation:
        parts["joint_range_distances"] = JOINT_RANGE_DISTANCES
    return parts


def parse_recipe(data: Any) -> Recipe:
    """The :class:`Recipe` of YAML data (a mapping).

    Raises ``ValueError`` naming the key for an unknown or missing key, a value of the wrong
    type, or one out of range."""
    return _build(Recipe, data)


def load_recipe(path: Path | str) -> Recipe:
    """The recipe in the YAML file ``path``.

    Raises ``ValueError`` for a file that is not YAML or not a recipe, and
    ``FileNotFoundError`` for no file."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text())
    except yaml.YAMLError as error:
        raise ValueError(f"{path} is not valid YAML: {error}") from error
    try:
        return parse_recipe(data)
    except ValueError as error:
        raise ValueError(f"{path}: {error}") from error


@dataclass(frozen=True)
class LearnResult:
    """Where a run wrote its policy, and the policy's validation and test benchmarks (None
    with ``validation_reaches`` or ``test_reaches`` 0)."""

    policy: Path
    validation: BenchmarkResult | None
    test: BenchmarkResult | None = None

    @property
    def scores(self) -> dict[str, BenchmarkResult]:
        """The benchmarks the run scored, validation before test."""
        found = {"validation": self.validation, "test": self.test}
        return {split: result for split, result in found.items() if result is not None}


def run_recipe(
    path: Path | str,
    out: Path | str,
    backend: Backend | int = 1,
    progress: bool = True,
    plan_cache: Path | str | None = None,
) -> LearnResult:
    """Follow the recipe at ``path`` into ``out`` (module docstring): ``OUT/recipe.yml``,
    ``OUT/plans/``, ``OUT/members/member-K/`` (each round's data and weights), ``OUT/hard/``,
    the policy itself (``OUT/model.zip`` and ``OUT/run.json``,
    :func:`~mybot.agents.learning.policy.save_policy`), ``OUT/validation/`` (``benchmark.json``,
    ``benchmark.csv``, ``ratios.png``), then, from
    :func:`~mybot.agents.learning.scores.score_test`, ``OUT/test/`` (the same files), and last
    ``OUT/scores.json`` and ``OUT/scores.md``: both splits side by side.

    ``backend`` is a :class:`~mybot.agents.parallel.Backend` or a number of local processes;
    ``plan_cache`` keeps the plans instead of ``OUT/plans`` (runs may share one).

    Raises
    ------
    ValueError
        For a bad recipe, an ``out`` that holds a run of another recipe, too few train reaches
        left for a stage, or a policy that meets no joint range on the hard stage's screening.
    """
    path, out = Path(path), Path(out)
    text = path.read_text()
    recipe = load_recipe(path)
    train = TrainReaches()
    distill_seeds = train.take(recipe.distill.reaches)
    fresh_seeds = [] if recipe.fresh is None else train.take(recipe.fresh.reaches)
    screen_seeds = [] if recipe.hard is None else train.take(recipe.hard.screen)
    validation = validation_reaches(recipe.validation_reaches) if recipe.validation_reaches else []
    _claim(out, recipe, text)
    backend = as_backend(backend)
    with backend:
        cache = out / "plans" if plan_cache is None else Path(plan_cache)
        plans = load_or_plan(distill_seeds + fresh_seeds, cache, backend, progress)
        by_seed = {plan.seed: plan for plan in plans}
        networks, rounds = [], {}
        for k, seed in enumerate(recipe.member_seeds):
            name = f"member-{k}"
            workspace = recipe.workspace(out / "members" / name, by_seed, seed, backend, progress)
            network, rounds[name] = _member(recipe, distill_seeds, fresh_seeds, workspace)
            networks.append(network)
        network = networks[0] if len(networks) == 1 else combine(networks, recipe.hidden)
        if recipe.hard is not None:
            workspace = recipe.workspace(out / "hard", by_seed, recipe.seed, backend, progress)
            rounds["hard"] = _hard_stage(recipe.hard, recipe, network, screen_seeds, workspace)
        if not (out / RUN_FILE).is_file():  # written last: the policy is complete
            record = {
                "recipe": {"name": path.name, "content": text},
                "commit": git_commit() or "unknown",
                "seeds": recipe.member_seeds,
                "versions": package_versions(),
                "rounds": rounds,
            }
            temporary = out / ".policy.tmp"
            if temporary.exists():
                shutil.rmtree(temporary)
            save_policy(network, recipe.env_kwargs, temporary, record)
            for name in sorted(os.listdir(temporary), key=lambda name: name == RUN_FILE):
                os.replace(temporary / name, out / name)
            temporary.rmdir()
        result = None
        if validation:
            factory = RunPolicy(out)
            result = benchmark_policy(
                factory, "validation", len(validation), factory.env_kwargs(), backend,
                progress=progress, label=f"{path.stem} ({path.name})",
                store=out / VALIDATION_DIR / "units",
            )  # fmt: skip
            result.write(out / VALIDATION_DIR)
        # last, on the finished policy alone: nothing above reads what it scores
        test = None
        if recipe.test_reaches:
            test = score_test(out, recipe.test_reaches, backend, progress)
    learned = LearnResult(out, result, test)
    if learned.scores:
        write_scores(out, learned.scores)
    return learned


def _member(
    recipe: Recipe, distill_seeds: list[int], fresh_seeds: list[int], workspace: Workspace
) -> tuple[ResidualNetwork, list[dict[str, Any]]]:
    """One member: a network from its seed through the distill and fresh stages."""
    stage = recipe.distill
    network = new_network(recipe.hidden, recipe.observation_dim, workspace.seed)
    distilled = distill_rounds(
        distill_seeds, stage.noise, stage.epochs, stage.learning_rate, stage.dagger_rounds,
        stage.dagger_beta, stage.dagger_epochs, stage.dagger_learning_rate, recipe.batch_size,
    )  # fmt: skip
    records = dagger(network, distilled, workspace, (DISTILL_STREAM,))
    if recipe.fresh is not None:
        fresh = recipe.fresh
        store = DatasetStore(workspace.directory)
        earlier = aggregate([store.read(round_.name) for round_ in distilled])
        schedule = fresh_rounds(
            fresh_seeds, fresh.rounds, fresh.noise, fresh.epochs, fresh.learning_rate,
            recipe.batch_size,
        )  # fmt: skip
        records += dagger(network, schedule, workspace, (FRESH_STREAM,), earlier=earlier)
    return network, records


def _hard_stage(
    stage: HardStage,
    recipe: Recipe,
    network: ResidualNetwork | ResidualEnsemble,
    seeds: list[int],
    workspace: Workspace,
) -> list[dict[str, Any]]:
    """Screen ``network`` on ``seeds``, keep the hard reaches and the anchors (one unit), and
    run the hard rounds on it in place."""
    store = DatasetStore(workspace.directory)
    if SCREENING not in store:
        visits = screen(network, seeds, workspace, (SCREEN_STREAM,))
        costs = [visit.joint_range_cost for visit in visits]
        hard = hard_reaches(seeds, costs, stage.hard)
        _, rng = randomness(recipe.seed, SCREEN_STREAM)
        anchors = anchor_reaches(seeds, hard, stage.anchors, rng)
        summary = {
            "reaches": len(seeds),
            "with_joint_range_cost": int(sum(cost > 0 for cost in costs)),
            "mean_joint_range_cost": float(sum(costs) / len(costs)),
            "mean_cost": float(sum(visit.cost for visit in visits) / len(visits)),
            "hard_seeds": hard,
        }
        if anchors:
            samples = anchor_samples(network, visits, anchors)
        else:
            width, count = recipe.observation_dim, len(members(network))
            samples = Samples(np.zeros((0, width)), np.zeros((count, 0, CONTROL_DIM)))
        store.write(SCREENING, samples, summary)
    summary, anchors = store.summary(SCREENING), store.read(SCREENING)
    schedule = hard_rounds(
        summary["hard_seeds"], stage.rounds, stage.epochs, stage.learning_rate, recipe.batch_size
    )
    records = dagger(
        network, schedule, workspace, (HARD_STREAM,), anchors=anchors if len(anchors) else None
    )
    return [{"screening": summary}, *records]


def _claim(out: Path, recipe: Recipe, text: str) -> None:
    """Keep the recipe in ``out``, or check that the one kept there is ``recipe``."""
    kept = out / RECIPE_FILE
    if kept.is_file():
        stored = load_recipe(kept)
        if stored != recipe:
            ours, theirs = _flat(asdict(recipe)), _flat(asdict(stored))
            differ = [key for key in sorted(ours.keys() | theirs.keys())
                      if ours.get(key) != theirs.get(key)]  # fmt: skip
            raise ValueError(
                f"{out} holds a run of another recipe ({kept}: "
                + ", ".join(f"{k} = {theirs.get(k)!r}, not {ours.get(k)!r}" for k in differ)
                + "): use another --out, or delete it to start over"
            )
        return
    out.mkdir(parents=True, exist_ok=True)
    temporary = kept.with_name(f".{RECIPE_FILE}.tmp")
    temporary.write_text(text)
    os.replace(temporary, kept)


def _flat(data: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    flat: dict[str, Any] = {}
    for key, value in data.items():
        if isinstance(value, dict):
            flat |= _flat(value, f"{prefix}{key}.")
        else:
            flat[f"{prefix}{key}"] = value
    return flat


def _build(cls: type, data: Any) -> Any:
    """``cls(**data)`` with every key checked against its fields and every value against its
    type, errors naming the key."""
    where = f"{cls.SECTION}." if cls.SECTION else ""
    if not isinstance(data, dict):
        name = cls.SECTION or "a recipe"
        raise ValueError(f"{name} must be a mapping of settings, got {type(data).__name__}")
    known = {field.name: field for field in fields(cls)}
    unknown = sorted(set(data) - set(known))
    if unknown:
        raise ValueError(f"unknown key {where}{unknown[0]} (known: {', '.join(sorted(known))})")
    hints = typing.get_type_hints(cls)
    values = {}
    for name, field in known.items():
        if name not in data:
            if field.default is MISSING:
                raise ValueError(f"missing key {where}{name}")
            continue
        values[name] = _value(hints[name], data[name], f"{where}{name}")
    return cls(**values)


def _value(kind: Any, value: Any, key: str) -> Any:
    """``value`` as the type ``kind`` of the setting ``key``."""
    origin, arguments = typing.get_origin(kind), typing.get_args(kind)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in arguments:
            return None
        (inner,) = [a for a in arguments if a is not type(None)]
        return _value(inner, value, key)
    if isinstance(kind, type) and hasattr(kind, "SECTION"):
        return _build(kind, value)
    if origin is tuple:
        if not isinstance(value, list):
            raise ValueError(f"{key} must be a list, got {value!r}")
        return tuple(_value(arguments[0], item, key) for item in value)
    if kind is str:
        if not isinstance(value, str):
            raise ValueError(f"{key} must be a name, got {value!r}")
        return value
    if kind is bool:
        if not isinstance(value, bool):
            raise ValueError(f"{key} must be true or false, got {value!r}")
        return value
    if kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{key} must be an integer, got {value!r}")
        return value
    if kind is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ValueError(f"{key} must be a number, got {value!r}")
        return float(value)
    raise TypeError(f"no reader for {kind} ({key})")


def _at_least(stage: Any, name: str, low: int) -> None:
    value = getattr(stage, name)
    if value < low:
        where = f"{stage.SECTION}." if stage.SECTION else ""
        raise ValueError(f"{where}{name} must be at least {low}, got {value}")


def _positive(stage: Any, name: str) -> None:
    value = getattr(stage, name)
    if not value > 0:
        where = f"{stage.SECTION}." if stage.SECTION else ""
        raise ValueError(f"{where}{name} must be positive, got {value}")


def _noise_levels(stage: Any, name: str, empty: bool) -> None:
    levels = getattr(stage, name)
    if (not levels and not empty) or any(not level >= 0 or level == float("inf")
                                         for level in levels):  # fmt: skip
        amount = "a list of" if empty else "one or more"
        raise ValueError(
            f"{stage.SECTION}.{name} must be {amount} finite torque-rate noise levels >= 0 "
            f"(Nm/s), got {list(levels)}"
        )
