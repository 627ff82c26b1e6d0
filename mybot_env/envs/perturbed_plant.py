"""A perturbed plant: the MyBot envs' ``plant`` keyword, to measure a controller on an arm that
is not the model it was designed on.

::

    env = gym.make(
        "mybot_env:MyBotArmReach-v1",
        plant=PlantPerturbation(mass_scale=0.1, com_offset=0.005, damping=0.05, action_delay=1),
    )

``plant`` takes a :class:`PlantPerturbation` or a dict of its fields; ``None`` (the default)
leaves the env exactly as it is. It composes with every other keyword (``reference_residual``
included) and pickles with the env.

Why a keyword and not a wrapper: the mismatch lives inside ``reset`` and ``step``, between the
reference computed on the model, the model that integrates and the model whose kinematics the
observation and the reward read. A wrapper sees only actions and observations: it could delay
actions and add noise, but not step the true arm while the reward tracks the nominal reference
at the true state, nor hold the true arm at rest at the start. A keyword keeps one env, one
spec (``gym.make`` records it, vector envs and pickles rebuild it) and one set of spaces.

## Which model is which

- ``env.unwrapped.model``: the nominal model (Table I, as corrected in
  :mod:`mybot_env.arm_parameters`): all the controller knows. The reference (IK, minimum-jerk
  path, computed torque), the cost and the observation's kinematics are computed on it, and the
  renderer draws it. Editing it changes what the controller knows and, from the next reset,
  the plant copied from it: it is not the way to perturb the plant.
- ``env.unwrapped.plant_model``: the model that steps ``env.unwrapped.data``, the true arm; at
  each reset a fresh copy of ``model`` with the episode's drawn parameters
  (``env.unwrapped.plant_parameters``, a :class:`PlantParameters`). Without ``plant`` (and
  before the first reset) it is ``model`` itself. An edit of it lasts until the next reset.
- ``env.unwrapped.data`` and ``env.unwrapped.state``: the true (noise-free) state of the arm.

The perturbation changes only inertial parameters, damping and friction, never the kinematics
(body and site positions, joint axes), so the poses of the nominal model are the true arm's.

## What ``reset`` does

1. As without the option: the episode's task and its reference on the nominal model, drawn
   from ``env.np_random``: the same reset seed gives the same task with or without a plant.
2. The plant's parameters are drawn (below) and ``plant_model`` becomes the copy of ``model``
   with them, its constants recomputed (``mj_setConst``).
3. The start state is the reference's x*_0 (with ``reset_noise_scale``'s noise on q and qdot,
   as without the option) with the start torque replaced by eq. (5)'s computed torque at x*_0
   on the plant: the path starts at rest, so this is the true arm's gravity torque, and the
   true arm is at rest (qacc = 0), as a real arm holds its pose before it moves. The reference,
   x*_0's torque included, stays the nominal one: x_0 - x*_0 shows the torque the model lacks.
4. The delay line is emptied and the episode's noise streams start.

Reset's ``info`` adds the drawn parameters: ``plant_mass_scale`` (7,), ``plant_inertia_scale``
(7,), ``plant_com_offset`` (7, 3) in m, ``plant_damping`` (7,) and ``plant_frictionloss`` (7,).

## What ``step`` does

The commanded torque rate u_i is the clipped action times ``action_scale``, as without the
option. The plant receives

    applied_i = u_{i-k} + w_i,    u_{i-k} = 0 for i < k,    w_i ~ N(0, diag(torque_rate_noise^2)),

(k = ``action_delay``; the first command reaches the arm at step k) and steps with it (eqs.
15-16 on ``plant_model``). The reward is eq. (7) to the nominal reference at the true state
x_i with the commanded u_i: minus the return is the J of the controller's commands along the
trajectory the true arm took. ``info["torque_rate"]`` is the commanded u_i,
``info["applied_torque_rate"]`` (added) the applied one, and ``info["torque_change"]`` is
Ts |applied_i|, the true torque change. The observation is the env's own of the true state
plus N(0, ``observation_noise``^2) on its measured entries 0-32 (q, qdot, tau and the errors to
the reference; the phase and the task poses are exact); the reward and ``env.state`` never see
that noise. With a delay the k pending commands are state that the observation does not show,
as on a real arm.

## Drawn parameters

For each link l = 1..7 (bodies ``link1`` .. ``link7``), with a_l, b_l ~ U(-1, 1) and r_l
uniform in the unit ball, independently:

- mass m_l (1 + ``mass_scale`` a_l) and inertia tensor I_l (1 + ``inertia_scale`` b_l), the
  whole tensor about the CoM scaled (principal axes kept, so it stays physical); each level
  must lie in [0, 1) so that every scale stays positive;
- CoM c_l + ``com_offset`` r_l (m, in the link's frame): uniform in a ball of that radius.

``damping`` (Nm s/rad, MuJoCo's ``dof_damping``) and ``frictionloss`` (Nm, Coulomb friction,
``dof_frictionloss``) are set per joint as given, not drawn (the nominal model has neither).
The unit deviations a, b, r are drawn whatever the levels (common random numbers): one seed at
level 0.1 and 0.2 gives the same perturbation, twice as large.

## Seeding

The plant draws from a stream of its own, ``SeedSequence(seed, spawn_key=(PLANT_STREAM,))``
of the reset seed (:data:`PLANT_STREAM`; of ``env.np_random_seed`` at a first reset without
one), never from ``env.np_random``, so it does not change the task a seed draws.
``reset(seed=s)`` restarts the stream; each reset draws from it the episode's parameters, then
the seeds of its two noise streams (torque rate and observation: turning one on leaves the
other's draws as they are). The same seed gives the same sequence of plants and noises.
With ``PlantPerturbation(seed=s)`` the parameters are instead drawn at every reset from a fresh
stream of s, the same plant every episode (one robot, many tasks): the plant of the first
episode after ``reset(seed=s)``. The noises keep following the reset seed.
"""

from __future__ import annotations

import copy
import numbers
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from typing import Any

import mujoco
import numpy as np

from mybot_env.envs.arguments import OBSERVATION_LAYOUT
from mybot_env.model import CONTROL_DIM
from mybot_env.reference import ReferenceTrajectory, computed_torque

PLANT_STREAM = 0x706C616E74
"""Spawn key of the plant's random stream under the reset seed (``b"plant"`` as an integer)."""

MEASURED = slice(0, OBSERVATION_LAYOUT["pose_velocity_error"].stop)
"""Observation entries that ``observation_noise`` perturbs: q, qdot, tau and the errors (0-32)."""

LINKS = slice(1, 1 + CONTROL_DIM)
"""Body ids of ``link1`` .. ``link7`` (body 0 is the world)."""


def _level(value: Any, name: str, below_one: bool = False) -> float:
    """A level as a float; ValueError unless finite, >= 0 (and < 1 where ``below_one``)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name} must be a number, got {value!r}")
    level = float(value)
    if not (np.isfinite(level) and level >= 0):
        raise ValueError(f"{name} must be a finite number >= 0, got {value!r}")
    if below_one and level >= 1:
        raise ValueError(
            f"{name} must be < 1: the scales 1 + U(-{name}, {name}) must stay positive, "
            f"got {value!r}"
        )
    return level


def _levels(value: Any, size: int, name: str, unit: str) -> float | tuple[float, ...]:
    """A number or ``size`` numbers, each finite and >= 0; a float or a tuple of floats."""
    if isinstance(value, numbers.Real) and not isinstance(value, bool):
        return _level(value, name)
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as error:
        raise ValueError(
            f"{name} must be a number or {size} numbers ({unit}), got {value!r}"
        ) from error
    if array.shape != (size,) or not (np.all(np.isfinite(array)) and np.all(array >= 0)):
        raise ValueError(
            f"{name} must be a number or {size} numbers ({unit}), each finite and >= 0, "
            f"got {value!r}"
        )
    return tuple(array.tolist())


@dataclass(frozen=True)
class PlantPerturbation:
    """How the plant differs from the nominal model (module docstring); all off by default.

    Parameters
    ----------
    mass_scale, inertia_scale : float
        Levels x in [0, 1): each link's mass (inertia tensor) is scaled by 1 + U(-x, x).
    com_offset : float
        Radius (m) of the ball each link's CoM moves in, uniformly.
    damping : float or (7,)
        Joint damping (Nm s/rad), per joint or one for all.
    frictionloss : float or (7,)
        Coulomb friction (Nm), per joint or one for all.
    action_delay : int
        k >= 0: the torque rate applied at step i is the one commanded at i - k (zero before).
    torque_rate_noise : float or (7,)
        Standard deviation (Nm/s) of the Gaussian noise added to the applied torque rate.
    observation_noise : float or (33,)
        Standard deviation of the Gaussian noise added to observation entries 0-32, in their
        units (rad, rad/s, Nm, m, rad, m/s, rad/s; :data:`MEASURED`).
    seed : int or None
        None: a new plant per episode from the reset seed's stream; an int >= 0: that seed's
        plant at every reset.

    Raises
    ------
    ValueError
        For a negative or non-finite level, a scale level >= 1, a delay that is not an int
        >= 0, an array of the wrong size or a negative seed.
    """

    mass_scale: float = 0.0
    inertia_scale: float = 0.0
    com_offset: float = 0.0
    damping: float | tuple[float, ...] = 0.0
    frictionloss: float | tuple[float, ...] = 0.0
    action_delay: int = 0
    torque_rate_noise: float | tuple[float, ...] = 0.0
    observation_noise: float | tuple[float, ...] = 0.0
    seed: int | None = None

    def __post_init__(self) -> None:
        checked = {
            "mass_scale": _level(self.mass_scale, "mass_scale", below_one=True),
            "inertia_scale": _level(self.inertia_scale, "inertia_scale", below_one=True),
            "com_offset": _level(self.com_offset, "com_offset"),
            "damping": _levels(self.damping, CONTROL_DIM, "damping", "Nm s/rad"),
            "frictionloss": _levels(self.frictionloss, CONTROL_DIM, "frictionloss", "Nm"),
            "torque_rate_noise": _levels(
                self.torque_rate_noise, CONTROL_DIM, "torque_rate_noise", "Nm/s"
            ),
            "observation_noise": _levels(
                self.observation_noise, MEASURED.stop, "observation_noise", "observation units"
            ),
        }
        delay = self.action_delay
        if isinstance(delay, bool) or not isinstance(delay, numbers.Integral) or delay < 0:
            raise ValueError(
                f"action_delay must be a whole number of steps >= 0 (an int), got {delay!r}"
            )
        checked["action_delay"] = int(delay)
        seed = self.seed
        if seed is not None and (
            isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or seed < 0
        ):
            raise ValueError(f"seed must be None or an int >= 0, got {seed!r}")
        for name, value in checked.items():
            object.__setattr__(self, name, value)

    @classmethod
    def of(cls, plant: PlantPerturbation | Mapping[str, Any]) -> PlantPerturbation:
        """``plant`` itself, or the perturbation a dict of its fields names.

        Raises
        ------
        ValueError
            For another type or an unknown field (and from the checks above).
        """
        if isinstance(plant, cls):
            return plant
        if isinstance(plant, Mapping):
            unknown = sorted(set(plant) - {field.name for field in fields(cls)})
            if unknown:
                raise ValueError(
                    f"unknown plant field(s) {unknown}; PlantPerturbation takes "
                    f"{[field.name for field in fields(cls)]}"
                )
            return cls(**plant)
        raise ValueError(
            f"plant must be None, a PlantPerturbation or a dict of its fields, got "
            f"{type(plant).__name__}"
        )


@dataclass(frozen=True)
class PlantParameters:
    """One episode's plant: per link (7,) mass and inertia scales and CoM offsets (7, 3) in m,
    per joint damping (Nm s/rad) and Coulomb friction (Nm) (7,)."""

    mass_scale: np.ndarray
    inertia_scale: np.ndarray
    com_offset: np.ndarray
    damping: np.ndarray
    frictionloss: np.ndarray

    @classmethod
    def draw(cls, perturbation: PlantPerturbation, rng: np.random.Generator) -> PlantParameters:
        """The parameters of ``perturbation`` from ``rng``'s unit deviations (module docstring)."""
        mass, inertia = rng.uniform(-1.0, 1.0, (2, CONTROL_DIM))
        direction = rng.normal(size=(CONTROL_DIM, 3))
        radius = rng.random(CONTROL_DIM) ** (1 / 3)  # uniform in the unit ball
        ball = direction * (radius / np.linalg.norm(direction, axis=1))[:, None]
        return cls(
            mass_scale=1.0 + perturbation.mass_scale * mass,
            inertia_scale=1.0 + perturbation.inertia_scale * inertia,
            com_offset=perturbation.com_offset * ball,
            damping=np.broadcast_to(perturbation.damping, (CONTROL_DIM,)).astype(float),
            frictionloss=np.broadcast_to(perturbation.frictionloss, (CONTROL_DIM,)).astype(float),
        )

    def applied_to(self, nominal: mujoco.MjModel) -> mujoco.MjModel:
        """A copy of ``nominal`` with these parameters and its constants recomputed."""
        model = copy.copy(nominal)
        model.body_mass[LINKS] *= self.mass_scale
        model.body_inertia[LINKS] *= self.inertia_scale[:, None]
        model.body_ipos[LINKS] += self.com_offset
        model.dof_damping[:] = self.damping
        model.dof_frictionloss[:] = self.frictionloss
        mujoco.mj_setConst(model, mujoco.MjData(model))
        return model

    def info(self) -> dict[str, np.ndarray]:
        """The parameters as reset's ``info`` reports them (``plant_`` + field name)."""
        return {f"plant_{name}": value.copy() for name, value in asdict(self).items()}


class PerturbedPlant:
    """One env's plant over its episodes: the drawn parameters and model, the delay line and
    the noise streams (module docstring). The env calls :meth:`reset` after its own reset's
    draws, :meth:`applied_torque_rate` in each step and :meth:`observed` on each observation."""

    def __init__(self, perturbation: PlantPerturbation) -> None:
        self.perturbation = perturbation
        self.parameters: PlantParameters | None = None
        self.model: mujoco.MjModel | None = None
        self._torque_std = np.broadcast_to(perturbation.torque_rate_noise, (CONTROL_DIM,))
        self._observation_std = np.broadcast_to(perturbation.observation_noise, (MEASURED.stop,))
        self._noisy_torque = bool(np.any(self._torque_std > 0))
        self._noisy_observation = bool(np.any(self._observation_std > 0))
        self._pending = np.zeros((perturbation.action_delay, CONTROL_DIM))
        self._next = 0  # row of _pending that holds the command due now
        self._stream: np.random.Generator | None = None
        self._torque_noise = self._observation_noise = np.random.default_rng(0)

    @staticmethod
    def _stream_of(seed: int) -> np.random.Generator:
        return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(PLANT_STREAM,)))

    def reset(self, nominal: mujoco.MjModel, seed: int | None, env_seed: int) -> None:
        """Draw the episode's plant from a copy of ``nominal`` and restart the delay and noises.

        ``seed`` is the reset's (None: continue the stream), ``env_seed`` the env's
        ``np_random_seed`` (the stream's seed at a first reset without one; -1, a generator
        set by hand, gives a fresh entropy seed).
        """
        if seed is not None or self._stream is None:
            start = seed if seed is not None else env_seed
            self._stream = self._stream_of(start) if start >= 0 else np.random.default_rng()
        fixed = self.perturbation.seed
        source = self._stream if fixed is None else self._stream_of(fixed)
        self.parameters = PlantParameters.draw(self.perturbation, source)
        self.model = self.parameters.applied_to(nominal)
        torque_seed, observation_seed = self._stream.integers(2**63, size=2)
        self._torque_noise = np.random.default_rng(torque_seed)
        self._observation_noise = np.random.default_rng(observation_seed)
        self._pending[:] = 0.0
        self._next = 0

    def start_torque(self, reference: ReferenceTrajectory) -> np.ndarray:
        """Eq. (5) at the reference's x*_0 on the plant: the torque that holds the true arm."""
        desired, task = reference.desired, reference.task
        data = mujoco.MjData(self.model)
        data.qpos[:] = desired.positions[0]
        data.qvel[:] = desired.velocities[0]
        return computed_torque(
            self.model,
            data,
            desired.positions[0],
            desired.velocities[0],
            desired.accelerations[0],
            task.kp,
            task.kv,
        )

    def applied_torque_rate(self, torque_rate: np.ndarray) -> np.ndarray:
        """The torque rate the plant receives now: the one commanded k steps ago, plus noise."""
        applied = torque_rate
        if len(self._pending):
            applied = self._pending[self._next].copy()
            self._pending[self._next] = torque_rate
            self._next = (self._next + 1) % len(self._pending)
        if self._noisy_torque:
            applied = applied + self._torque_noise.normal(0.0, self._torque_std)
        return applied

    def observed(self, observation: np.ndarray) -> np.ndarray:
        """A copy of ``observation`` with the observation noise on its measured entries."""
        observation = observation.copy()
        if self._noisy_observation:
            observation[MEASURED] += self._observation_noise.normal(0.0, self._observation_std)
        return observation
