"""quad2d_env: the planar quadrotor of Li et al. (ICRA 2020) as a Gymnasium environment.

``import quad2d_env`` registers ``Quad2DTarget-v0``::

    import gymnasium as gym
    import quad2d_env

    env = gym.make("Quad2DTarget-v0", delay=0.018)          # one drone
    venv = gym.make_vec("Quad2DTarget-v0", num_envs=4096)    # native batch (gymnasium >= 1.0)
"""

from __future__ import annotations

# Threading: the native kernel chooses its thread count per call. Batches below
# quad2d_env._sim.PAR_MIN drones (2048) run on the calling thread alone; larger ones use the
# kernel's own thread pool (QUAD2D_NUM_THREADS, default 0: every core, kept only while it
# measures faster than one thread), whose workers sleep between steps, so no core a learner
# needs is spun on. The kernel links no OpenMP runtime, so torch's threads are untouched.
import gymnasium as gym

from .config import PAPER_INITIAL_BOX, Quad2DConfig, QuadParams, make_config
from .dynamics import CONTROL_NAMES, STATE_NAMES, casadi_dynamics, dynamics, hover_state
from .quad2d_target import Quad2DTargetEnv
from .rendering import plot_trajectory
from .simulator import Simulator

__version__ = "0.1.0"

__all__ = [
    "PAPER_INITIAL_BOX",
    "Quad2DConfig",
    "QuadParams",
    "make_config",
    "STATE_NAMES",
    "CONTROL_NAMES",
    "casadi_dynamics",
    "dynamics",
    "hover_state",
    "Quad2DTargetEnv",
    "Simulator",
    "plot_trajectory",
    "make_vec",
]

ENV_ID = "Quad2DTarget-v0"

if ENV_ID not in gym.registry:
    gym.register(
        id=ENV_ID,
        entry_point="quad2d_env.quad2d_target:make_registered",
        max_episode_steps=2000,  # Quad2DConfig.max_episode_time / dt
        vector_entry_point="quad2d_env.vector:Quad2DTargetVectorEnv",
    )

WAYPOINTS_ENV_ID = "Quad2DWaypoints-v0"

if WAYPOINTS_ENV_ID not in gym.registry:
    gym.register(
        id=WAYPOINTS_ENV_ID,
        entry_point="quad2d_env.quad2d_waypoints:make_registered",
        max_episode_steps=Quad2DConfig().max_episode_steps,
        vector_entry_point="quad2d_env.waypoints_vector:Quad2DWaypointsVectorEnv",
    )


def make_vec(num_envs: int, config: Quad2DConfig | None = None, **overrides):
    """The native batched environment on any installed gymnasium (0.29 or 1.x)."""
    from .vector import Quad2DTargetVectorEnv

    return Quad2DTargetVectorEnv(num_envs=num_envs, config=config, **overrides)
