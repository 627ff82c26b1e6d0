"""Our planner beside Crocoddyl's FDDP and mim-solvers' CSQP on the same arm, in one run.

Two measurements, each printed as a table:

(a) Joint ranges on reaches. Each ``MyBotArmReach-v1`` reach (``--seeds``, the first
    ``--tasks`` of them) is planned three times, one solver after another:

    - ``ours``: ``plan(task, reference=...)`` (the env's reference, so that no solver's time
      includes computing it), with whatever joint-range handling ``plan`` has;
    - ``crocoddyl FDDP``: the joint ranges as a state-bound cost, a quadratic barrier
      (``ActivationModelQuadraticBarrier``) on the state, zero inside the ranges;
    - ``mim-solvers CSQP``: the joint ranges as hard bounds, a ``ConstraintModelResidual`` on
      the state, with the filter line search off (``use_filter_line_search = False``) and
      ``eps_abs`` = ``--csqp-eps-abs``, ``eps_rel`` = 0.

    Per solver it reports how many plans converged, the largest joint-range violation over every
    state of every plan (rad; the peers' own states), the median and p99 solve time and
    iterations, and J_peer / J_ours per reach (median, max) on our scale: the peer's torques
    replayed through our model (:func:`torque_replay`) and scored by our cost, eq. (7) with its
    joint-range term (:func:`mybot_env.cost.trajectory_cost`). The torque-controlled peers choose
    tau_0 too, which our problem holds fixed in x_0; the replay starts from x_0 with the peer's
    tau_0, and the table notes how far that is from the reference's. A line below the table
    gives the reference's own J / J_ours and violation (where the peers' optimum lies beside
    it, see below), and how far the peers' states lie from our replay of their torques (the
    two models' dynamics agreeing along the plans).

(b) Time per iteration on the paper task (:meth:`Task.paper`). Our iLQR as
    ``benchmarks/bench_fast_ddp.py`` times it (:func:`bench_fast_ddp.timed_solve`: the default
    iLQR on the analytic derivatives from eq. (9), with its split into Jacobians, cost
    derivatives, backward and forward pass) and Crocoddyl's FDDP on the torque-control problem
    of (a), solved ``--repeats`` times, interleaved; each solve's wall time over its iterations
    (one iteration: one set of derivatives, one backward pass and at most one line search, so
    FDDP's final converged pass counts as ours does), as medians with their range, and the ratio
    FDDP / ours of each interleaved pair.

The peers' problem. Pinocchio's model of the arm is read from our MJCF
(``pinocchio.buildModelFromMJCF``); its forward dynamics are checked against MuJoCo's on random
states (:func:`dynamics_difference`), and it is built from Table I
(:mod:`mybot_env.arm_parameters`) instead where they disagree. State (q, qdot), control tau,
``DifferentialActionModelFreeFwdDynamics`` in ``IntegratedActionModelRK`` (RK4, Ts, N of the
task). Its costs mirror eq. (7) as closely as Crocoddyl allows (:func:`node_costs`): the end
effector's translation (W1's 10) and rotation (W1's 0.1, on Crocoddyl's log-map rotation error,
not our Z-Y-X Euler-angle error) towards the reference pose, its velocity in the world-aligned
frame towards the reference's (W2: 1 linear, 0.1 angular), and in place of W3, which weighs the
torque rate that torque control has no variable for, ``--tau-weight`` on tau_i - tau*_i. Every
term is scaled as ours, Ts/2 r'Wr: RK4 integration multiplies a running cost by Ts (the average
of its four stages, where ours takes the knot), and the terminal costs carry Ts in their weights.
Each peer starts from the reference's torques tau*_i, held over step i (eq. 9's analogue), and
its rollout. Without a torque-rate term the reference, which tracks its own poses by
construction, is close to the peers' optimum, so J_peer / J_ours mostly measures what W3 adds
to our problem, not how well a peer solves its own.

The peers' whole cost is then multiplied by ``--cost-scale``. A constant factor leaves their
optimum where it is, but their tests are absolute and made for costs of order one: FDDP's
``th_stop`` on the squared gradient, CSQP's KKT ``termination_tolerance`` and the ADMM of its
QPs, whose penalty rho restarts at 0.1 with every solve: beside Hessians of order Ts W it lets
each QP move the iterate a little only, so that with the factor 1 (costs as ours, far below
one) CSQP crawls, and FDDP stops where its gradient is small in absolute terms.

Threads: ``--threads`` cores (default 1) for ours and the peers alike. The process is pinned to
that many cores, which our analytic derivatives take as their thread count, and each peer
problem's ``nthreads`` is set to it; on a shared machine more threads than free cores make
crocoddyl's and mim-solvers' per-node parallel loops wait on each other.

Set-up: the peers need ``pin==4.0.0`` (with pin 4.1.0, crocoddyl 3.2.1 crashes on frame-residual
costs), the main venv pins 4.1.0, so they live in a venv of their own;
``benchmarks/peers-constraints.txt`` pins all of it (the main packages at ``constraints.txt``'s
versions, the Pinocchio pair at 4.0.0), and is used alone, as the two files disagree on pin::

    python3 -m venv .venv-peers
    .venv-peers/bin/pip install -c benchmarks/peers-constraints.txt -e . crocoddyl mim-solvers

Run from the repository root::

    .venv-peers/bin/python benchmarks/bench_peers.py [--tasks 3] [--repeats 5] [--out DIR]

``--out DIR`` writes ``DIR/bench_peers.json`` and ``DIR/bench_peers.md``.
"""

from __future__ import annotations

import argparse
import inspect
import json
import os
import statistics
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Literal

try:
    import crocoddyl  # before mim_solvers, whose bindings build on crocoddyl's
    import mim_solvers
    import pinocchio
except ImportError as missing:
    sys.exit(
        f"bench_peers.py needs crocoddyl, mim-solvers and pin 4.0.0 ({missing.name} is missing): "
        "python3 -m venv .venv-peers && .venv-peers/bin/pip install -c "
        "benchmarks/peers-constraints.txt -e . crocoddyl mim-solvers, then run it with "
        ".venv-peers/bin/python"
    )

import gymnasium as gym
import mujoco
import numpy as np
from bench_fast_ddp import SolveTiming, timed_solve
from tqdm import tqdm

import mybot_env  # noqa: F401  (registers the ids)
from mybot.agents.atomic_files import write_text
from mybot.planning.analytic_derivatives import AnalyticRK4Provider
from mybot.planning.joint_range_constraint import range_excursion
from mybot.planning.plan import plan
from mybot.planning.problem import MyBotProblem
from mybot_env.arm_parameters import (
    COM_DISTANCES,
    JOINT_NAMES,
    JOINT_RANGES,
    LINK_LENGTHS,
    MASSES,
    MODEL_INERTIAS,
)
from mybot_env.cost import TrackingCost, trajectory_cost
from mybot_env.dynamics import rollout
from mybot_env.kinematics import ArmKinematics, euler_to_rotation
from mybot_env.model import END_EFFECTOR_SITE, load_model, model_path
from mybot_env.reference import ReferenceTrajectory, compute_reference
from mybot_env.task import Task

DEFAULT_SEEDS = [*range(7000, 7020), 7146]
WARM_UP_REACH = 1123
"""A reach planned before anything is timed (not among the default seeds), so that the compiled
kernels a reach needs beyond the paper task's are loaded."""
SOLVERS = ("ours", "crocoddyl FDDP", "mim-solvers CSQP")
DYNAMICS_TOLERANCE = 1e-5
"""Largest :func:`dynamics_difference` at which a Pinocchio model is taken: above what the
MJCF's inertia tensors, written to 10 decimals, make the model built from Table I's exact ones
differ by, and far below what a misread mass, inertia or frame gives."""
LINK_DIRECTIONS = np.array([[0.0, 1.0, 0.0]] + [[0.0, 0.0, -1.0]] * 6)
"""Direction of each link from its joint with all joints at zero (link 1 along +y, the others
hanging along -z), the layout of ``assets/mybot_arm.xml``'s header."""
JOINT_AXES = {"X": pinocchio.JointModelRX, "Y": pinocchio.JointModelRY, "Z": pinocchio.JointModelRZ}

Bounds = Literal["barrier", "constraint"]


@dataclass(frozen=True)
class PeerSettings:
    """The peers' cost weights and solver settings (module docstring)."""

    tau_weight: float
    barrier_weight: float
    cost_scale: float
    max_iterations: int
    csqp_eps_abs: float
    threads: int


@dataclass(frozen=True)
class Solve:
    """One plan of one reach by one solver, scored on our scale (for the reference itself, which
    is no solve: not converged, no iterations, no time)."""

    converged: bool
    iterations: int
    seconds: float
    violation: float
    cost: float
    tau0_offset: float
    replay_gap: float


def table_i_model() -> pinocchio.Model:
    """Pinocchio's model of the arm built from Table I: link lengths and directions, centres of
    mass, masses and the inertia tensors as corrected (:data:`MODEL_INERTIAS`), hinges about
    the axes the joint names give, with the end effector a frame at the last link's end."""
    model = pinocchio.Model()
    parent, offset = 0, np.zeros(3)
    for j, name in enumerate(JOINT_NAMES):
        placement = pinocchio.SE3(np.eye(3), offset)
        parent = model.addJoint(parent, JOINT_AXES[name[-1]](), placement, name)
        com = COM_DISTANCES[j] * LINK_DIRECTIONS[j]
        model.appendBodyToJoint(
            parent, pinocchio.Inertia(MASSES[j], com, MODEL_INERTIAS[j]), pinocchio.SE3.Identity()
        )
        model.lowerPositionLimit[j], model.upperPositionLimit[j] = JOINT_RANGES[j]
        offset = LINK_LENGTHS[j] * LINK_DIRECTIONS[j]
    frame = pinocchio.Frame(
        END_EFFECTOR_SITE,
        parent,
        pinocchio.SE3(np.eye(3), offset),
        pinocchio.FrameType.OP_FRAME,
    )
    model.addFrame(frame)
    model.gravity.linear = np.array([0.0, 0.0, -9.81])
    return model


def dynamics_difference(model: pinocchio.Model, mj_model: mujoco.MjModel, count: int = 20) -> float:
    """max |qdd| difference (rad/s^2) between Pinocchio's ABA on ``model`` and MuJoCo's forward
    dynamics (torques in ``act``, as the arm's integrator actuators hold them), and between
    the end effector's pose and velocity in both (m, rad, m/s, rad/s), over ``count`` random
    states: q uniform in the ranges, qdot and tau standard normal."""
    rng = np.random.default_rng(0)
    data, mj_data = model.createData(), mujoco.MjData(mj_model)
    kinematics = ArmKinematics(mj_model)
    frame = model.getFrameId(END_EFFECTOR_SITE)
    worst = 0.0
    for _ in range(count):
        q = rng.uniform(JOINT_RANGES[:, 0], JOINT_RANGES[:, 1])
        qdot, tau = rng.standard_normal(7), rng.standard_normal(7)
        mj_data.qpos[:], mj_data.qvel[:], mj_data.act[:] = q, qdot, tau
        mujoco.mj_forward(mj_model, mj_data)
        acceleration = pinocchio.aba(model, data, q, qdot, tau)
        pinocchio.forwardKinematics(model, data, q, qdot)
        placement = pinocchio.updateFramePlacement(model, data, frame)
        velocity = pinocchio.getFrameVelocity(model, data, frame, pinocchio.LOCAL_WORLD_ALIGNED)
        pose, pose_velocity = kinematics.pose_and_velocity(q, qdot)
        worst = max(
            worst,
            float(np.max(np.abs(acceleration - mj_data.qacc))),
            float(np.max(np.abs(placement.translation - pose[:3]))),
            float(np.max(np.abs(placement.rotation - euler_to_rotation(pose[3:])))),
            float(np.max(np.abs(np.r_[velocity.linear, velocity.angular] - pose_velocity))),
        )
    return worst


def peer_model(mj_model: mujoco.MjModel) -> tuple[pinocchio.Model, str, float]:
    """Pinocchio's model of the arm, where it came from ("MJCF" or "Table I") and its
    :func:`dynamics_difference` to MuJoCo's.

    Raises
    ------
    RuntimeError
        If neither model's dynamics agree with MuJoCo's within :data:`DYNAMICS_TOLERANCE`.
    """
    model = pinocchio.buildModelFromMJCF(str(model_path()))
    difference = dynamics_difference(model, mj_model)
    if difference <= DYNAMICS_TOLERANCE:
        return model, "MJCF", difference
    fallback = table_i_model()
    fallback_difference = dynamics_difference(fallback, mj_model)
    if fallback_difference > DYNAMICS_TOLERANCE:
        raise RuntimeError(
            f"Pinocchio's arm differs from MuJoCo's by {difference:.2e} (read from the MJCF) and "
            f"{fallback_difference:.2e} (built from Table I), over {DYNAMICS_TOLERANCE:.0e}: "
            "check assets/mybot_arm.xml against mybot_env/arm_parameters.py"
        )
    return fallback, "Table I", fallback_difference


def node_costs(
    state: crocoddyl.StateMultibody,
    reference: ReferenceTrajectory,
    i: int,
    settings: PeerSettings,
    bounds: Bounds,
) -> crocoddyl.CostModelSum:
    """The peer's costs at node i (0 <= i <= N; module docstring): pose and velocity tracking of
    the reference's node i with W1 and W2, the torque regularisation (not at N) and, with
    ``bounds="barrier"``, the joint-range barrier. Each weighted so that the integrated cost is
    Ts/2 r'Wr: 1 on running nodes (RK4 multiplies by Ts), Ts on the terminal one."""
    nu, task = state.nv, reference.task
    terminal = i == task.horizon
    scale = settings.cost_scale * (task.timestep if terminal else 1.0)
    frame = state.pinocchio.getFrameId(END_EFFECTOR_SITE)
    pose, velocity = reference.poses[i], reference.pose_velocities[i]
    w_pose, w_velocity = task.weights.pose, task.weights.velocity
    costs = crocoddyl.CostModelSum(state, nu)
    residuals = {
        "translation": (
            crocoddyl.ResidualModelFrameTranslation(state, frame, pose[:3], nu),
            w_pose[:3],
        ),
        "rotation": (
            crocoddyl.ResidualModelFrameRotation(state, frame, euler_to_rotation(pose[3:]), nu),
            w_pose[3:],
        ),
        "velocity": (
            crocoddyl.ResidualModelFrameVelocity(
                state,
                frame,
                pinocchio.Motion(velocity[:3], velocity[3:]),
                pinocchio.LOCAL_WORLD_ALIGNED,
                nu,
            ),
            w_velocity,
        ),
    }
    for name, (residual, weights) in residuals.items():
        activation = crocoddyl.ActivationModelWeightedQuad(np.asarray(weights, dtype=float))
        costs.addCost(name, crocoddyl.CostModelResidual(state, activation, residual), scale)
    if not terminal:
        torque = crocoddyl.ResidualModelControl(state, reference.states[i, 14:21].copy())
        costs.addCost(
            "torque", crocoddyl.CostModelResidual(state, torque), settings.tau_weight * scale
        )
    if bounds == "barrier":
        barrier = crocoddyl.ActivationModelQuadraticBarrier(
            crocoddyl.ActivationBounds(*state_bounds())
        )
        residual = crocoddyl.ResidualModelState(state, np.zeros(state.nx), nu)
        costs.addCost(
            "joint_ranges",
            crocoddyl.CostModelResidual(state, barrier, residual),
            settings.barrier_weight * scale,
        )
    return costs


def state_bounds() -> tuple[np.ndarray, np.ndarray]:
    """Lower and upper bounds (14,) of the peers' state (q, qdot): the joint ranges on q, none
    on qdot."""
    unbounded = np.full(7, np.inf)
    return np.r_[JOINT_RANGES[:, 0], -unbounded], np.r_[JOINT_RANGES[:, 1], unbounded]


def peer_problem(
    model: pinocchio.Model, reference: ReferenceTrajectory, settings: PeerSettings, bounds: Bounds
) -> crocoddyl.ShootingProblem:
    """The torque-control problem of ``reference`` (module docstring) from its x*_0, with the
    joint ranges as a barrier cost or, ``bounds="constraint"``, as hard state bounds."""
    state = crocoddyl.StateMultibody(model)
    actuation = crocoddyl.ActuationModelFull(state)
    task = reference.task
    nodes = []
    for i in range(task.horizon + 1):
        costs = node_costs(state, reference, i, settings, bounds)
        if bounds == "constraint":
            constraints = crocoddyl.ConstraintModelManager(state, state.nv)
            residual = crocoddyl.ResidualModelState(state, np.zeros(state.nx), state.nv)
            constraints.addConstraint(
                "joint_ranges", crocoddyl.ConstraintModelResidual(state, residual, *state_bounds())
            )
            dynamics = crocoddyl.DifferentialActionModelFreeFwdDynamics(
                state, actuation, costs, constraints
            )
        else:
            dynamics = crocoddyl.DifferentialActionModelFreeFwdDynamics(state, actuation, costs)
        step = 0.0 if i == task.horizon else task.timestep
        nodes.append(crocoddyl.IntegratedActionModelRK(dynamics, crocoddyl.RKType.four, step))
    problem = crocoddyl.ShootingProblem(reference.states[0, :14].copy(), nodes[:-1], nodes[-1])
    problem.nthreads = settings.threads
    return problem


@dataclass(frozen=True)
class PeerResult:
    """A peer solve: states (N+1, 14), torques (N, 7), whether it converged, its iterations
    (derivative evaluations and backward passes) and wall time."""

    states: np.ndarray
    torques: np.ndarray
    converged: bool
    iterations: int
    seconds: float


def solve_peer(
    problem: crocoddyl.ShootingProblem,
    reference: ReferenceTrajectory,
    settings: PeerSettings,
    solver_name: str,
) -> PeerResult:
    """Solve ``problem`` with FDDP or CSQP from the reference's torques and their rollout (timed
    together, as ours times its first rollout)."""
    if solver_name == "crocoddyl FDDP":
        solver = crocoddyl.SolverFDDP(problem)
    else:
        solver = mim_solvers.SolverCSQP(problem)
        solver.use_filter_line_search = False
        solver.eps_abs = settings.csqp_eps_abs
        solver.eps_rel = 0.0
    torques = list(reference.states[:-1, 14:21].copy())
    start = time.perf_counter()
    states = problem.rollout(torques)
    converged = solver.solve(states, torques, settings.max_iterations, True)
    seconds = time.perf_counter() - start
    # solver.iter: the iteration (from 0) they stopped in, or the cap where they ran out
    return PeerResult(
        states=np.array(solver.xs),
        torques=np.array(solver.us),
        converged=bool(converged),
        iterations=min(solver.iter + 1, settings.max_iterations),
        seconds=seconds,
    )


def torque_replay(
    mj_model: mujoco.MjModel, reference: ReferenceTrajectory, torques: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """States (N+1, 21) and torque rates (N, 7) of our model that hold the torque tau_i over
    step i (eqs. 15-16): x_0 = (q*_0, qdot*_0, tau_0), u_i = (tau_{i+1} - tau_i) / Ts, and
    u_{N-1} = 0 (tau_N drives no step)."""
    rates = np.zeros_like(torques)
    rates[:-1] = np.diff(torques, axis=0) / reference.task.timestep
    initial = np.r_[reference.states[0, :14], torques[0]]
    return rollout(mj_model, initial, rates), rates


def range_violation(positions: np.ndarray) -> float:
    """max over rows and joints of how far q (T, 7) lies outside its range (rad; 0 inside)."""
    return range_excursion(positions, JOINT_RANGES[:, 0], JOINT_RANGES[:, 1])


def solve_reach(
    seed: int,
    env: gym.Env,
    pin_model: pinocchio.Model,
    mj_model: mujoco.MjModel,
    settings: PeerSettings,
) -> dict[str, Solve]:
    """Plan reach ``seed`` with the three solvers, each scored by our cost, beside the
    reference itself (``"reference"``: eq. 9's controls, no solve)."""
    env.reset(seed=seed)
    reference = env.unwrapped.reference
    cost = TrackingCost.for_reference(reference)
    kinematics = ArmKinematics(mj_model)
    start = time.perf_counter()
    ours = plan(reference.task, reference=reference)
    seconds = time.perf_counter() - start
    solves = {
        "reference": Solve(
            converged=False,
            iterations=0,
            seconds=0.0,
            violation=range_violation(reference.states[:, :7]),
            cost=trajectory_cost(cost, kinematics, reference.states, reference.actions).total,
            tau0_offset=0.0,
            replay_gap=0.0,
        ),
        "ours": Solve(
            converged=bool(ours.converged),
            iterations=ours.iterations,
            seconds=seconds,
            violation=range_violation(ours.X[:, :7]),
            cost=trajectory_cost(cost, kinematics, ours.X, ours.U).total,
            tau0_offset=0.0,
            replay_gap=0.0,
        ),
    }
    for name, bounds in (("crocoddyl FDDP", "barrier"), ("mim-solvers CSQP", "constraint")):
        problem = peer_problem(pin_model, reference, settings, bounds)
        peer = solve_peer(problem, reference, settings, name)
        states, rates = torque_replay(mj_model, reference, peer.torques)
        solves[name] = Solve(
            converged=peer.converged,
            iterations=peer.iterations,
            seconds=peer.seconds,
            violation=range_violation(peer.states[:, :7]),
            cost=trajectory_cost(cost, kinematics, states, rates).total,
            tau0_offset=float(np.max(np.abs(peer.torques[0] - reference.states[0, 14:21]))),
            replay_gap=float(np.max(np.abs(states[:, :14] - peer.states))),
        )
    return solves


def reach_summary(runs: dict[int, dict[str, Solve]]) -> list[dict[str, object]]:
    """Per solver: converged count, largest violation, solve time median / p99, iterations
    median / max, J / J_ours median / max, the largest |tau_0 - tau*_0| and the largest
    difference between a peer's states and our replay of its torques."""
    rows = []
    for name in SOLVERS:
        solves = [run[name] for run in runs.values()]
        seconds = [s.seconds for s in solves]
        ratios = [run[name].cost / run["ours"].cost for run in runs.values()]
        rows.append(
            {
                "solver": name,
                "converged": sum(s.converged for s in solves),
                "tasks": len(solves),
                "max_violation_rad": max(s.violation for s in solves),
                "median_s": statistics.median(seconds),
                "p99_s": float(np.percentile(seconds, 99)),
                "median_iterations": statistics.median(s.iterations for s in solves),
                "max_iterations": max(s.iterations for s in solves),
                "median_cost_ratio": statistics.median(ratios),
                "max_cost_ratio": max(ratios),
                "max_tau0_offset": max(s.tau0_offset for s in solves),
                "max_replay_gap": max(s.replay_gap for s in solves),
            }
        )
    return rows


def reference_summary(runs: dict[int, dict[str, Solve]]) -> dict[str, float]:
    """The reference's own J / J_ours (median, max) and its largest range violation."""
    ratios = [run["reference"].cost / run["ours"].cost for run in runs.values()]
    return {
        "median_cost_ratio": statistics.median(ratios),
        "max_cost_ratio": max(ratios),
        "max_violation_rad": max(run["reference"].violation for run in runs.values()),
    }


def per_iteration(
    pin_model: pinocchio.Model, settings: PeerSettings, repeats: int
) -> dict[str, object]:
    """Part (b) of the module docstring: ms per iteration of ours and of FDDP on the paper task,
    ``repeats`` interleaved solves each, with ours split as ``bench_fast_ddp.py`` splits it."""
    task = Task.paper()
    mj_model = load_model(timestep=task.timestep)
    reference = compute_reference(mj_model, task)
    provider = AnalyticRK4Provider(mj_model)
    problem = MyBotProblem(mj_model, reference, provider=provider)
    peer = peer_problem(pin_model, reference, settings, "barrier")
    timed_solve(problem)  # warm-up
    ours: list[SolveTiming] = []
    fddp: list[PeerResult] = []
    for _ in tqdm(range(repeats), desc="paper task", unit="pair"):
        ours.append(timed_solve(problem))
        fddp.append(solve_peer(peer, reference, settings, "crocoddyl FDDP"))
    ours_ms = [t.per_iteration for t in ours]
    fddp_ms = [1e3 * r.seconds / r.iterations for r in fddp]
    ratios = [f / o for f, o in zip(fddp_ms, ours_ms, strict=True)]
    split = {
        field: statistics.median(getattr(t, field) for t in ours)
        for field in ("jacobians", "cost_derivatives", "backward", "forward")
    }
    return {
        "repeats": repeats,
        "ours_threads": provider.threads,
        "ours_ms_per_iteration": {"median": statistics.median(ours_ms), "range": spread(ours_ms)},
        "ours_split_ms": split,
        "ours_iterations": statistics.median(t.result.iterations for t in ours),
        "ours_solve_ms": statistics.median(1e3 * t.result.timings["total"] for t in ours),
        "fddp_ms_per_iteration": {"median": statistics.median(fddp_ms), "range": spread(fddp_ms)},
        "fddp_iterations": statistics.median(r.iterations for r in fddp),
        "fddp_converged": sum(r.converged for r in fddp),
        "fddp_solve_ms": statistics.median(1e3 * r.seconds for r in fddp),
        "ratio_fddp_over_ours": {"median": statistics.median(ratios), "range": spread(ratios)},
    }


def spread(values: list[float]) -> list[float]:
    """[min, max] of ``values``."""
    return [min(values), max(values)]


def markdown(report: dict[str, object]) -> str:
    """The two tables of ``report`` (as :func:`main` builds it) in markdown, each under a line
    of what it was measured with."""
    settings, reference = report["settings"], report["reference"]
    lines = [
        f"Reaches (MyBotArmReach-v1) seeds {report['seeds']}. Pinocchio model from "
        f"{report['model_source']} (max difference to MuJoCo's dynamics and end-effector "
        f"kinematics {report['model_difference']:.1e}). plan() parameters naming ranges or "
        f"hard bounds: {report['plan_range_options'] or 'none'}. Peers: cost x "
        f"{settings['cost_scale']:g}, tau weight {settings['tau_weight']:g}, FDDP barrier "
        f"weight {settings['barrier_weight']:g}, CSQP eps_abs {settings['csqp_eps_abs']:g}, "
        f"at most {settings['max_iterations']} iterations; threads: ours "
        f"{report['paper_task']['ours_threads']}, peers {report['crocoddyl_threads']}.",
        "",
        "| solver | converged | max violation (rad) | median s | p99 s | iterations median / "
        "max | J / J_ours median | J / J_ours max | max abs(tau_0 - tau*_0) (N m) |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for row in report["reaches"]:
        lines.append(
            f"| {row['solver']} | {row['converged']}/{row['tasks']} | "
            f"{row['max_violation_rad']:.2e} | {row['median_s']:.3f} | {row['p99_s']:.3f} | "
            f"{row['median_iterations']:g} / {row['max_iterations']} | "
            f"{row['median_cost_ratio']:.4f} | {row['max_cost_ratio']:.4f} | "
            f"{row['max_tau0_offset']:.3g} |"
        )
    gap = max(row["max_replay_gap"] for row in report["reaches"])
    lines += [
        "",
        f"The reference itself (eq. 9, no solve): J / J_ours median "
        f"{reference['median_cost_ratio']:.4f}, max {reference['max_cost_ratio']:.4f}, max "
        f"violation {reference['max_violation_rad']:.2e} rad. Peers' states against our replay "
        f"of their torques: max difference {gap:.1e}.",
    ]
    paper = report["paper_task"]
    lines += [
        "",
        f"Paper task, {paper['repeats']} interleaved solves each (median [min, max]); ours as "
        "bench_fast_ddp.py solves it (from eq. 9), FDDP on the problem above:",
        "",
        "| solver | ms / iteration | iterations | solve ms |",
        "| --- | --- | --- | --- |",
        f"| ours (iLQR, analytic) | {fmt_range(paper['ours_ms_per_iteration'])} | "
        f"{paper['ours_iterations']:g} | {paper['ours_solve_ms']:.1f} |",
        f"| crocoddyl FDDP | {fmt_range(paper['fddp_ms_per_iteration'])} | "
        f"{paper['fddp_iterations']:g} ({paper['fddp_converged']}/{paper['repeats']} converged) | "
        f"{paper['fddp_solve_ms']:.1f} |",
        "",
        f"FDDP / ours per iteration: {fmt_range(paper['ratio_fddp_over_ours'])}. Ours split "
        "(ms per iteration): "
        + ", ".join(f"{name} {value:.2f}" for name, value in paper["ours_split_ms"].items())
        + ".",
    ]
    return "\n".join(lines) + "\n"


def fmt_range(value: dict[str, object]) -> str:
    """``median [min, max]`` of a {median, range} entry."""
    low, high = value["range"]
    return f"{value['median']:.2f} [{low:.2f}, {high:.2f}]"


def range_options() -> list[str]:
    """The parameters of ``plan`` whose names mention joint ranges or hard bounds, with their
    defaults (``name=default``), to record which planner was measured."""
    parameters = inspect.signature(plan).parameters.values()
    return [f"{p.name}={p.default!r}" for p in parameters if "range" in p.name or "hard" in p.name]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=DEFAULT_SEEDS)
    parser.add_argument("--tasks", type=int, help="only the first N seeds")
    parser.add_argument("--repeats", type=int, default=5, help="paper-task solves per solver")
    parser.add_argument("--tau-weight", type=float, default=1e-3, help="weight on tau - tau*")
    parser.add_argument("--barrier-weight", type=float, default=100.0, help="FDDP barrier weight")
    parser.add_argument(
        "--cost-scale", type=float, default=100.0, help="factor on the peers' whole cost"
    )
    parser.add_argument("--max-iterations", type=int, default=300, help="peers' iteration cap")
    parser.add_argument("--csqp-eps-abs", type=float, default=1e-5)
    parser.add_argument(
        "--threads", type=int, default=1, help="cores for ours and the peers alike (default 1)"
    )
    parser.add_argument("--out", type=Path, help="write DIR/bench_peers.json and .md")
    args = parser.parse_args()
    seeds = args.seeds[: args.tasks]
    cores = sorted(os.sched_getaffinity(0))
    if not 1 <= args.threads <= len(cores):
        parser.error(f"--threads must be 1 to {len(cores)}, the cores this process may use")
    # our derivatives run one thread per core the process may use; the peers get as many
    os.sched_setaffinity(0, cores[: args.threads])
    settings = PeerSettings(
        args.tau_weight,
        args.barrier_weight,
        args.cost_scale,
        args.max_iterations,
        args.csqp_eps_abs,
        args.threads,
    )

    mj_model = load_model()
    pin_model, source, difference = peer_model(mj_model)
    env = gym.make("MyBotArmReach-v1")
    plan(Task.paper())  # compile and load numba's kernels before anything is timed
    env.reset(seed=WARM_UP_REACH)
    plan(env.unwrapped.task, reference=env.unwrapped.reference)
    runs = {
        seed: solve_reach(seed, env, pin_model, mj_model, settings)
        for seed in tqdm(seeds, desc="reaches", unit="task")
    }
    report = {
        "seeds": seeds,
        "settings": asdict(settings),
        "plan_range_options": range_options(),
        "crocoddyl_threads": peer_problem(
            pin_model, env.unwrapped.reference, settings, "barrier"
        ).nthreads,
        "model_source": source,
        "model_difference": difference,
        "reaches": reach_summary(runs),
        "reference": reference_summary(runs),
        "per_reach": {
            str(seed): {n: asdict(s) for n, s in run.items()} for seed, run in runs.items()
        },
        "paper_task": per_iteration(pin_model, settings, args.repeats),
    }
    text = markdown(report)
    print(text, end="")
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        write_text(args.out / "bench_peers.json", json.dumps(report, indent=2) + "\n")
        write_text(args.out / "bench_peers.md", text)


if __name__ == "__main__":
    main()
