"""crane: deep-RL lifting path planning for tower cranes (reproduction and extension).

Importing the package registers the Gymnasium environment `crane/TowerCrane-v0`.
"""

from __future__ import annotations

__version__ = "0.1.0"

import gymnasium as _gym

if "crane/TowerCrane-v0" not in _gym.registry:
    _gym.register(
        id="crane/TowerCrane-v0",
        entry_point="cranecli.world.env:TowerCraneEnv",
        max_episode_steps=None,  # the env truncates at its own 150-step limit
    )
