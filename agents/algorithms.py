"""The SB3 algorithms and warm starts the project trains with: the one list of their names.

Importing this module imports neither torch nor stable-baselines3 (the optional ``rl`` extra),
so that command-line parsers can offer the choices before training is asked for;
:func:`algorithm_class` imports stable-baselines3 when a class is needed.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from stable_baselines3.common.base_class import BaseAlgorithm

ALGORITHM_NAMES: tuple[str, ...] = ("ppo", "sac", "td3")
"""``--algo`` choices; each is the lower-case name of a stable-baselines3 class."""
OFF_POLICY_ALGORITHMS: tuple[str, ...] = ("sac", "td3")
"""Those with a replay buffer (replay seeding, action noise, critic warm-up)."""
WARM_STARTS: tuple[str, ...] = ("none", "bc", "demos", "bc+demos")
"""``"bc"``: behaviour cloning; ``"demos"``: replay seeding; ``"bc+demos"``: both."""


def check_algorithm(algo: str) -> str:
    """Return ``algo`` if it is one of :data:`ALGORITHM_NAMES`, else raise ValueError."""
    if algo not in ALGORITHM_NAMES:
        raise ValueError(f"algo must be one of {sorted(ALGORITHM_NAMES)}, got {algo!r}")
    return algo


def algorithm_class(algo: str) -> type[BaseAlgorithm]:
    """The stable-baselines3 class of ``algo`` ("ppo" -> ``stable_baselines3.PPO``)."""
    import stable_baselines3

    return getattr(stable_baselines3, check_algorithm(algo).upper())
