"""Stable-baselines3 training (PPO, SAC, TD3) on the MyBot envs, warm-started from DDP.

:func:`~.trainer.train` runs one training from a :class:`~.trainer.TrainingConfig`;
:func:`~.trainer.resume_training` continues an interrupted one;
:func:`~.loading.load_trained` loads a finished (or checkpointed) agent with its observation
normalization. The ``mybot train`` and ``mybot evaluate`` commands are thin layers over these.
One concern per module:

- :mod:`.hyperparameters`: the RL-Zoo-format yaml files and their validation;
- :mod:`.artifacts`: the on-disk layout, the run record (run.json) and checkpoint I/O;
- :mod:`.callbacks`: progress bar, periodic checkpoints, evaluations, critic warm-up;
- :mod:`.warm_start`: behaviour cloning / DAgger and replay seeding from demonstrations;
- :mod:`.trainer`: the training and its resumption;
- :mod:`.loading`: trained agents for inference.

The algorithm and warm-start names are in :mod:`mybot.agents.algorithms`.
"""

# The names the mybot train and mybot evaluate commands still import from here.
from mybot.agents.training.artifacts import RunRecord
from mybot.agents.training.hyperparameters import load_hyperparameters
from mybot.agents.training.loading import load_agent
from mybot.agents.training.trainer import TrainingConfig, TrainingResult, resume_training, train

__all__ = [
    "RunRecord",
    "TrainingConfig",
    "TrainingResult",
    "load_agent",
    "load_hyperparameters",
    "resume_training",
    "train",
]
