"""The quadrotor swarm world: Crazyflie dynamics, SDF columns, collisions, scenarios.

Pure JAX, Brax-shaped, and free of any knowledge of policies or training. Importing it pins
XLA's CPU numerics so that results are the same on every x86-64 CPU (`envs.numerics`).
"""

from envs import numerics

numerics.pin()  # before anything compiles: XLA reads its flags when the backend starts

# ruff: noqa: E402

from envs.config import SCENARIOS, ConfigError, EnvConfig, VehicleParams
from envs.controller import ControllerGains, controller_act_fn, geometric_controller
from envs.env import QuadSwarmEnv, episode_metrics, reset, step
from envs.observation import OBS_LAYOUT, observe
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
    "QuadSwarmEnv",
    "RolloutResult",
    "State",
    "VehicleParams",
    "WorldState",
    "controller_act_fn",
    "episode_metrics",
    "geometric_controller",
    "make_world",
    "make_worlds",
    "observe",
    "reset",
    "rollout",
    "step",
    "summarise",
]
