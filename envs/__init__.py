"""The quadrotor swarm world: Crazyflie dynamics, SDF columns, collisions, scenarios.

Pure JAX, Brax-shaped, and free of any knowledge of policies or training. Importing it changes
no process-wide setting: a program that wants the results every x86-64 CPU reproduces calls
`envs.numerics.pin()` once, before its first JAX computation (the `lae` command, the tests and
the benchmarks do).
"""

from envs import numerics
from envs.config import SCENARIOS, ConfigError, EnvConfig, VehicleParams
from envs.controller import ControllerGains, controller_act_fn, geometric_controller
from envs.env import QuadSwarmEnv, episode_metrics, reset, step
from envs.observation import OBS_LAYOUT, observe
from envs.params import EnvParams, Randomisation, Randomised, randomise
from envs.runner import RolloutResult, make_worlds, rollout, summarise
from envs.state import COLLISION_KINDS, State, WorldState
from envs.world import make_world

__all__ = [
    "COLLISION_KINDS",
    "OBS_LAYOUT",
    "SCENARIOS",
    "ConfigError",
    "ControllerGains",
    "EnvConfig",
    "EnvParams",
    "QuadSwarmEnv",
    "Randomisation",
    "Randomised",
    "RolloutResult",
    "State",
    "VehicleParams",
    "WorldState",
    "controller_act_fn",
    "episode_metrics",
    "geometric_controller",
    "make_world",
    "make_worlds",
    "numerics",
    "observe",
    "randomise",
    "reset",
    "rollout",
    "step",
    "summarise",
]
