"""``mybot evaluate``: the torque-change cost (eq. 7) of an SB3 model or of the DDP expert.

Runs one episode per seed S, S+1, ..., S+N-1 and prints mean and standard deviation of J
(minus the return), its torque-rate term, the total torque change sum |delta tau| and the
final end-effector position error (:func:`mybot.agents.evaluation.evaluate_policy_cost`).

``--model PATH --algo ppo|sac|td3`` loads a stable-baselines3 model (a .zip, or a ``mybot
train`` output directory holding ``model.zip``); its VecNormalize statistics are read from
``--vecnormalize PATH`` or, if that is not given, from ``vecnormalize.pkl`` beside the model
when present (:func:`mybot.agents.training.load_agent`). ``--policy DIR`` takes a policy
directory (any shipped policy, or a ``mybot train`` output): its algorithm, env and env keywords
come from its run.json. ``--expert MODE`` evaluates the DDP expert
(:class:`mybot.agents.expert.DDPExpert`) instead.
"""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from mybot.agents.algorithms import ALGORITHM_NAMES
from mybot.agents.evaluation import evaluate_policy_cost
from mybot.agents.expert import EXPERT_MODES, DDPExpert

DEFAULT_ENV = "mybot_env:MyBotArm-v0"


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "evaluate",
        help="episode cost J of an SB3 model or the DDP expert",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    policy = parser.add_mutually_exclusive_group(required=True)
    policy.add_argument("--model", type=Path, help="an SB3 model (.zip) or a training run's dir")
    policy.add_argument(
        "--policy", type=Path, help="a policy directory (model.zip, run.json), e.g. a shipped one"
    )
    policy.add_argument("--expert", choices=EXPERT_MODES, help="evaluate the DDP expert")
    parser.add_argument("--algo", choices=ALGORITHM_NAMES, help="the model's SB3 algorithm")
    parser.add_argument("--vecnormalize", type=Path, help="VecNormalize statistics (.pkl)")
    parser.add_argument(
        "--env", default=None, help=f"env id (default: the --policy's, else {DEFAULT_ENV})"
    )
    parser.add_argument(
        "--env-kwargs",
        type=json.loads,
        default={},
        metavar="JSON",
        help="gym.make keywords, e.g. '{\"reset_noise_scale\": 0.01}'",
    )
    parser.add_argument("--episodes", type=int, default=10, help="episodes (default 10)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the first episode")
    parser.add_argument("--json", type=Path, help="also write the numbers to this JSON file")
    parser.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    if args.episodes < 1:
        raise ValueError(f"--episodes must be at least 1, got {args.episodes}")
    if not isinstance(args.env_kwargs, dict):
        raise ValueError(f"--env-kwargs must be a JSON object, got {args.env_kwargs!r}")
    if args.policy is not None:
        _from_policy_directory(args)
    args.env = args.env or DEFAULT_ENV
    normalize: Callable[[np.ndarray], np.ndarray] | None = None
    if args.expert is not None:
        if args.algo or args.vecnormalize:
            raise ValueError("--algo and --vecnormalize go with --model, not --expert")
        policy: Any = DDPExpert(args.env, mode=args.expert, env_kwargs=args.env_kwargs)
        description: dict[str, Any] = policy.settings()
    else:
        if args.algo is None:
            raise ValueError(f"--model needs --algo (one of {', '.join(ALGORITHM_NAMES)})")
        policy, normalize, description = _load_model(args)
    seeds = list(range(args.seed, args.seed + args.episodes))
    result = evaluate_policy_cost(policy, args.env, seeds, args.env_kwargs, normalize)
    if isinstance(policy, DDPExpert):
        policy.close()
    label = f"DDP expert ({args.expert})" if args.expert else f"{args.algo} model {args.model}"
    print(f"{label} on {args.env} {args.env_kwargs or ''}, seeds {seeds[0]}..{seeds[-1]}")
    print(result.table())
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"policy": description, **result.to_dict()}, indent=2))
        print(f"wrote {args.json}")
    return 0


def _from_policy_directory(args: argparse.Namespace) -> None:
    """Fill ``--model``, ``--algo``, ``--env`` and ``--env-kwargs`` (under those given) from the
    run.json of the ``--policy`` directory."""
    from mybot.agents.training import RunRecord  # imports stable-baselines3 (the rl extra)

    record = RunRecord.read(args.policy)
    args.model, args.algo = args.policy, args.algo or record.algo
    args.env = args.env or record.env_id
    args.env_kwargs = {**record.env_kwargs, **args.env_kwargs}


def _load_model(
    args: argparse.Namespace,
) -> tuple[Any, Callable[[np.ndarray], np.ndarray] | None, dict[str, Any]]:
    """The SB3 model, its observation normalization (or None) and a description."""
    from mybot.agents.training import load_agent  # imports stable-baselines3 (the rl extra)

    try:
        agent = load_agent(
            args.model, args.algo, args.vecnormalize, args.env, args.env_kwargs, "cpu"
        )
    except ValueError as error:
        raise ValueError(f"--model {args.model}: {error}") from error
    description = {
        "model": str(agent.model_path),
        "algo": args.algo,
        "vecnormalize": str(agent.vecnormalize_path) if agent.vecnormalize_path else None,
    }
    normalize = agent.vec_normalize.normalize_obs if agent.vec_normalize is not None else None
    return agent.model, normalize, description
