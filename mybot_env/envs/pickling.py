"""Pickling of the MyBot arm envs together with their episode in progress.

Gymnasium's :class:`~gymnasium.utils.EzPickle` pickles only the constructor's arguments, so an
unpickled env would be a fresh one. :class:`EpisodePickle` adds the episode: the reference
(MyBotArmReach-v0 draws one per episode), MuJoCo's integration state (x = [q, qdot, tau] and
the simulation time), the step index i, whether a reset is needed, the random generator, the
observation and the perturbed plant's episode (its model, delay line and noise streams). A
``pickle`` round trip or ``copy.deepcopy`` (a ``SubprocVecEnv`` start, a checkpoint) then
continues the episode with the same steps, rewards and noise.
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np
from gymnasium import utils

_INTEGRATION = mujoco.mjtState.mjSTATE_INTEGRATION


class EpisodePickle(utils.EzPickle):
    """EzPickle with the episode, for :class:`mybot_env.envs.MyBotArmEnv` (its only host).

    The host holds ``model``, ``data``, ``reference``, ``step_index``, ``_needs_reset``,
    ``_obs``, ``_plant`` and Gymnasium's ``_np_random`` and ``_np_random_seed``;
    ``_install_reference`` makes a reference the tracked one and ``_forward`` runs MuJoCo's
    forward pass of a set state (``mj_forward``), as after every state the env sets.
    """

    def __getstate__(self) -> dict[str, Any]:
        """Constructor arguments (EzPickle) plus the episode: reference, MuJoCo state, RNG."""
        state = utils.EzPickle.__getstate__(self)
        mj_state = np.empty(mujoco.mj_stateSize(self.model, _INTEGRATION))
        mujoco.mj_getState(self.model, self.data, mj_state, _INTEGRATION)
        state["episode"] = {
            "reference": self.reference,
            "mj_state": mj_state,
            "step_index": self.step_index,
            "needs_reset": self._needs_reset,
            "np_random": (self._np_random, self._np_random_seed),
            "obs": self._obs.copy(),
            "plant": self._plant,
        }
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        """Rebuild the env from its constructor arguments, then restore the episode."""
        utils.EzPickle.__setstate__(self, state)
        episode = state["episode"]
        self._plant = episode["plant"]
        self._install_reference(episode["reference"])
        mujoco.mj_setState(self.model, self.data, episode["mj_state"], _INTEGRATION)
        self.step_index = episode["step_index"]
        self._needs_reset = episode["needs_reset"]
        self._np_random, self._np_random_seed = episode["np_random"]
        warmstart = self.data.qacc_warmstart.copy()
        self._forward()
        # the constraint solver's warm start, which _forward clears, steers the next step
        # wherever a constraint acts (joint friction, a joint at its range)
        self.data.qacc_warmstart[:] = warmstart
        self._obs[:] = episode["obs"]
