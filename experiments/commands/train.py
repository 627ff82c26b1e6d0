"""``mybot train``: SB3 PPO, SAC or TD3 on a MyBot env, optionally warm-started from DDP demos.

Writes OUT/model.zip, OUT/vecnormalize.pkl (SB3 pickles: load only your own runs), OUT/run.json,
OUT/checkpoint/ and TensorBoard logs in OUT/tb (see :mod:`mybot.agents.training`). Ctrl-C saves a
checkpoint; the same command with ``--resume`` continues it to the same --timesteps target.
``--algo ppo --init DIR`` starts from the policy in DIR (any shipped policy, e.g.
experiments/policies/reach-best) and fine-tunes it with PPO on its env and env keywords.
"""

from __future__ import annotations

import argparse
import sys
from importlib.resources import files
from pathlib import Path
from typing import TYPE_CHECKING

from mybot.agents.algorithms import ALGORITHM_NAMES, WARM_STARTS

if TYPE_CHECKING:
    from mybot.agents.training import TrainingResult

DEFAULT_ENV = "mybot_env:MyBotArm-v0"


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "train",
        help="train PPO/SAC/TD3 with stable-baselines3, optionally warm-started from DDP demos",
        description=__doc__,
    )
    parser.add_argument("--algo", choices=ALGORITHM_NAMES, required=True)
    parser.add_argument(
        "--env",
        default=None,
        help=f"env id, bare (MyBotArm-v0) or with its module (default: the --init policy's, "
        f"else {DEFAULT_ENV})",
    )
    parser.add_argument(
        "--init",
        type=Path,
        default=None,
        help="policy directory (model.zip, run.json) to start from and fine-tune (--algo ppo)",
    )
    parser.add_argument(
        "--timesteps", type=int, default=None, help="total agent steps (default: the config's)"
    )
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--warm-start", choices=WARM_STARTS, default="none")
    parser.add_argument("--demos", type=Path, default=None, help="demonstration directory")
    parser.add_argument(
        "--out", type=Path, default=None, help="output directory (default: results/train/...)"
    )
    parser.add_argument(
        "--config",
        type=Path,
        default=None,
        help="RL Zoo hyperparameter yaml keyed by bare env id, with the project's keys in its "
        "'mybot' section (default: the packaged configs/ALGO.yml)",
    )
    parser.add_argument(
        "--resume",
        action="store_true",
        help="continue the run in --out from its checkpoint, with the run's own settings "
        "(--timesteps, if given, is the new total target)",
    )
    parser.add_argument(
        "--dagger-iterations", type=int, default=None, help="DAgger rounds after BC"
    )
    parser.add_argument("--checkpoint-freq", type=int, default=10_000, help="agent steps")
    parser.add_argument("--eval-freq", type=int, default=5_000, help="agent steps (0: off)")
    parser.add_argument("--eval-episodes", type=int, default=5)
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.set_defaults(run=run)


def init_env(init: Path | None) -> str | None:
    """The env id of the ``--init`` policy's run.json (None without ``--init``)."""
    if init is None:
        return None
    from mybot.agents.training import RunRecord

    return RunRecord.read(init).env_id


def default_out(args: argparse.Namespace) -> Path:
    """results/train/ALGO-ENV-WARMSTART-seedS."""
    env = args.env.split(":")[-1]  # the bare id
    return Path("results", "train", f"{args.algo}-{env}-{args.warm_start}-seed{args.seed}")


def run(args: argparse.Namespace) -> int:
    from mybot.agents.training import TrainingConfig, load_hyperparameters, resume_training, train

    args.env = args.env or init_env(args.init) or DEFAULT_ENV
    out = args.out or default_out(args)
    if args.resume:
        result = resume_training(
            out,
            args.timesteps,
            progress=not args.no_progress,
            algo=args.algo,
            env_id=args.env,
        )
    else:
        config_file = args.config or Path(str(files("mybot.experiments") / "configs")) / (
            f"{args.algo}.yml"
        )
        result = train(
            TrainingConfig(
                algo=args.algo,
                env_id=args.env,
                out=out,
                hyperparameters=load_hyperparameters(config_file, args.algo, args.env),
                total_timesteps=args.timesteps,
                seed=args.seed,
                warm_start=args.warm_start,
                demos=args.demos,
                dagger_iterations=args.dagger_iterations,
                checkpoint_freq=args.checkpoint_freq,
                eval_freq=args.eval_freq,
                eval_episodes=args.eval_episodes,
                progress=not args.no_progress,
                config_file=config_file,
                init=args.init,
            )
        )
    return report(result)


def report(result: TrainingResult) -> int:
    """Print the outcome; 130 after an interruption, as for Ctrl-C elsewhere."""
    costs = ", ".join(f"{name} J = {value:.6g}" for name, value in result.costs.items())
    if result.interrupted:
        print(
            f"interrupted at {result.num_timesteps} of {result.total_timesteps} steps; "
            f"checkpoint in {result.out / 'checkpoint'}: rerun with --resume to continue",
            file=sys.stderr,
        )
        return 130
    print(f"trained {result.num_timesteps} steps; {costs}")
    print(f"wrote {result.out / 'model.zip'} and {result.out / 'run.json'}")
    return 0
