"""Stable-baselines3 training (PPO, SAC, TD3) on the MyBot envs, warm-started from DDP.

:func:`train` runs one training from a :class:`TrainingConfig`; :func:`resume_training`
continues an interrupted one; :func:`load_trained` loads a finished (or checkpointed) agent
with its observation normalization. The ``mybot train`` and ``mybot evaluate`` commands are
thin layers over these. One concern per module:

- :mod:`.hyperparameters`: the RL-Zoo-format yaml files and their validation;
- :mod:`.artifacts`: the on-disk layout, the run record (run.json) and checkpoint I/O;
- :mod:`.callbacks`: progress bar, periodic checkpoints, evaluations, critic warm-up;
- :mod:`.warm_start`: behaviour cloning / DAgger and replay seeding from demonstrations;
- :mod:`.trainer`: the training and its resumption;
- :mod:`.loading`: trained agents for inference.

The algorithm and warm-start names are in :mod:`mybot.agents.algorithms`.
"""

from mybot.agents.algorithms import ALGORITHM_NAMES, WARM_STARTS
from mybot.agents.training.artifacts import (
    CHECKPOINT_DIR,
    CHECKPOINT_FILE,
    MODEL_FILE,
    REPLAY_BUFFER_FILE,
    RUN_FILE,
    VECNORMALIZE_FILE,
    RunRecord,
    save_checkpoint,
)
from mybot.agents.training.callbacks import CriticWarmup, TqdmProgress
from mybot.agents.training.hyperparameters import (
    ALGORITHMS,
    PROJECT_KEYS,
    PROJECT_SECTION,
    Hyperparameters,
    canonical_env_id,
    load_hyperparameters,
    validate_hyperparameters,
)
from mybot.agents.training.loading import TrainedAgent, load_agent, load_trained
from mybot.agents.training.trainer import (
    TrainingConfig,
    TrainingResult,
    resume_training,
    train,
)

__all__ = [
    "ALGORITHMS",
    "ALGORITHM_NAMES",
    "CHECKPOINT_DIR",
    "CHECKPOINT_FILE",
    "MODEL_FILE",
    "PROJECT_KEYS",
    "PROJECT_SECTION",
    "REPLAY_BUFFER_FILE",
    "RUN_FILE",
    "VECNORMALIZE_FILE",
    "WARM_STARTS",
    "CriticWarmup",
    "Hyperparameters",
    "RunRecord",
    "TqdmProgress",
    "TrainedAgent",
    "TrainingConfig",
    "TrainingResult",
    "canonical_env_id",
    "load_agent",
    "load_hyperparameters",
    "load_trained",
    "resume_training",
    "save_checkpoint",
    "train",
    "validate_hyperparameters",
]
