"""Gymnasium environments on the simulator; importing this module registers them.

    >>> import gymnasium, simlidar.envs
    >>> env = gymnasium.make("simlidar/HumanTracking-v0", render_mode="rgb_array")

``simlidar/HumanTracking-v0``: a LiDAR on a planar mobile base follows a moving person
(:class:`simlidar.envs.human_tracking.HumanTrackingEnv`, whose docstring is the spec).
"""
from __future__ import annotations

import gymnasium

from simlidar.envs.human_tracking import HumanTrackingEnv

__all__ = ["HumanTrackingEnv"]

ENV_ID = "simlidar/HumanTracking-v0"

# The environment truncates at its own ``max_steps`` (an argument), so no TimeLimit is added
# here: a registered limit would silently cut episodes made longer through ``gymnasium.make``.
if ENV_ID not in gymnasium.registry:
    gymnasium.register(id=ENV_ID, entry_point="simlidar.envs.human_tracking:HumanTrackingEnv")
