"""Solver presets of the MyBot task: the paper's DDP (Sec. IV, Table II) and the robust default.

A preset fixes both the solver's settings (:func:`preset_options`) and where the dynamics
derivatives come from (:func:`preset_provider`):

- ``"paper"``: the paper's expert, full DDP (``method="ddp"``) for 10 iterations at the fixed
  step eps = 0.7 of eq. (14) without initial regularization (raised only after a failed
  backward pass or a non-finite trial), on Table II's central finite differences (eq. 13,
  alpha = 1e-5), so that it is the paper's DDP in every part;
- ``"default"``: the generic solver's defaults (:class:`DDPOptions`: regularization schedule,
  line search, stopping tolerances) with ``method="ilqr"``, on :func:`default_provider`'s
  derivatives: the compiled analytic ones of :class:`AnalyticRK4Provider` where they are the
  model's step (the nominal arm, and a plant with scaled masses, inertias, centres of mass or
  joint damping), MuJoCo's finite differences where they are not (friction loss).

:func:`mybot.planning.plan.plan` builds the problem and solves it with a preset.
"""

from __future__ import annotations

from typing import Literal

import mujoco

from mybot.optimizers.ddp_options import DDPOptions
from mybot.planning.analytic_derivatives import AnalyticRK4Provider, unmodelled_dynamics
from mybot.planning.derivatives import DynamicsDerivativeProvider, FiniteDifferenceProvider

Preset = Literal["default", "paper"]
PRESETS: tuple[Preset, ...] = ("default", "paper")

PAPER_SETTINGS: dict[str, object] = {"max_iterations": 10, "fixed_step": 0.7, "reg_init": 0.0}
"""The paper's solver settings beyond the method: 10 iterations at eps = 0.7, no initial
regularization."""


def _check(preset: str) -> None:
    if preset not in PRESETS:
        raise ValueError(f"preset must be 'default' or 'paper', got {preset!r}")


def preset_options(
    preset: Preset, method: Literal["ilqr", "ddp"] | None = None, **overrides: object
) -> DDPOptions:
    """The :class:`DDPOptions` of ``preset`` (module docstring); ``method`` replaces the
    preset's (``"ddp"`` for the paper, ``"ilqr"`` for the default) and ``overrides`` any other
    field, e.g. ``max_iterations`` or ``u_min``/``u_max``.

    Raises
    ------
    ValueError
        For an unknown preset or invalid options.
    """
    _check(preset)
    if preset == "paper":
        return DDPOptions(**({"method": method or "ddp"} | PAPER_SETTINGS | overrides))
    return DDPOptions(**({"method": method or "ilqr"} | overrides))


def default_provider(model: mujoco.MjModel) -> DynamicsDerivativeProvider:
    """The dynamics derivatives that fit ``model``: :class:`AnalyticRK4Provider` where its
    compiled step is the model's (:func:`unmodelled_dynamics` finds nothing), else
    :class:`FiniteDifferenceProvider` (eq. 13 on MuJoCo's own step).

    Friction loss is the case in point: MuJoCo solves it as a constraint at every RK4 stage,
    non-smooth in qdot, so the compiled dynamics do not model it; central differences of
    MuJoCo's step differentiate the plant the solver's rollouts step, where a smoothed friction
    in the compiled dynamics would differentiate another one.

    Raises
    ------
    ValueError
        If the model does not have the arm's layout.
    """
    if unmodelled_dynamics(model) is None:
        return AnalyticRK4Provider(model)
    return FiniteDifferenceProvider(model)


def preset_provider(model: mujoco.MjModel, preset: Preset) -> DynamicsDerivativeProvider:
    """The dynamics derivatives of ``preset``: :class:`FiniteDifferenceProvider` (Table II's
    eq. 13) for ``"paper"``, :func:`default_provider` for ``"default"``.

    Raises
    ------
    ValueError
        For an unknown preset.
    """
    _check(preset)
    return FiniteDifferenceProvider(model) if preset == "paper" else default_provider(model)
