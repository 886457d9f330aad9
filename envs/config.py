"""Frozen, hashable configuration of the quadrotor swarm world.

Values follow `shared/reference/quadswarm-reference.md` (QuadSwarm + Huang et al. 2024) unless a
comment says otherwise. Configs are static under `jit`: change one and the step recompiles.
"""

from __future__ import annotations

import dataclasses
import json
import math
from typing import Any, Literal

from envs.checks import ConfigError, check, field

SCENARIOS = ("o_random", "o_static_same_goal", "o_swap_goals")
Scenario = Literal["o_random", "o_static_same_goal", "o_swap_goals"]
__all__ = ["SCENARIOS", "ConfigError", "EnvConfig", "VehicleParams"]


@dataclasses.dataclass(frozen=True)
class VehicleParams:
    """Crazyflie 2.1."""

    mass: float = field(0.028, gt=0.0)
    inertia: tuple[float, float, float] = field((1.367e-5, 1.436e-5, 2.656e-5), gt=0.0)
    arm_xy: float = field(0.0325, gt=0.0)  # motor offset along x and y from the centre
    thrust_to_weight: float = field(1.9, gt=1.0)  # above 1, or it cannot hover
    yaw_torque_coeff: float = field(0.006, ge=0.0)  # yaw torque per newton of rotor thrust
    # Motor order FR, BR, BL, FL as (x, y) signs, and the spin direction of each rotor.
    motor_signs: tuple[tuple[float, float], ...] = ((1, -1), (-1, -1), (-1, 1), (1, 1))
    spin: tuple[float, float, float, float] = (-1.0, 1.0, -1.0, 1.0)
    # settle time of the motor lag; coefficient 4 dt / tau per sub-step
    motor_tau: float = field(0.15, gt=0.0)
    max_body_rate: float = field(40.0, gt=0.0)
    gravity: float = field(9.81, gt=0.0)

    def __post_init__(self) -> None:
        check(self)
        if len(self.motor_signs) != 4 or any(len(m) != 2 for m in self.motor_signs):
            raise ConfigError(f"VehicleParams.motor_signs: four (x, y) signs, got "
                              f"{self.motor_signs!r}")

    @property
    def arm(self) -> float:
        """Centre-to-motor distance, also the drone's collision radius (0.046 m)."""
        return round(math.hypot(self.arm_xy, self.arm_xy), 3)

    @property
    def max_thrust(self) -> float:
        """Per motor, newtons (0.1305 N)."""
        return self.gravity * self.mass * self.thrust_to_weight / 4.0

    @property
    def hover_cmd(self) -> float:
        """Normalised thrust command in [0, 1] that holds a hover (1 / thrust-to-weight)."""
        return 1.0 / self.thrust_to_weight


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """Everything that defines a world family. A (seed, EnvConfig) pair defines one world."""

    n_drones: int = field(8, ge=1)
    # fraction of the central grid's cells holding a column
    obstacle_density: float = field(0.2, ge=0.0, le=0.8)
    obstacle_diameter: float = field(0.6, gt=0.0)
    room_size: tuple[float, float, float] = field((10.0, 10.0, 10.0), gt=0.0)
    obstacle_area: float = field(8.0, gt=0.0)  # side of the central square cut into cells
    cell_size: float = field(1.0, gt=0.0)
    episode_steps: int = field(1500, ge=1)  # 15 s at 100 Hz
    sim_dt: float = field(0.005, gt=0.0)  # 200 Hz physics
    sim_substeps: int = field(2, ge=1)  # physics steps per policy step: policy at 100 Hz
    scenarios: tuple[Scenario, ...] = ("o_random", "o_static_same_goal")
    stochastic: bool = False  # motor (OU) and sensor noise of the reference
    grace_steps: int = 150  # metrics ignore collisions in the first 1.5 s
    # Neighbour observation.
    n_neighbours: int = 2
    neighbour_pos_clip: float = field(10.0, gt=0.0)
    neighbour_vel_clip: float = field(6.0, gt=0.0)
    sdf_spacing: float = field(0.1, gt=0.0)
    sdf_max: float = field(10.0, gt=0.0)  # only reached in empty rooms; see envs/sdf.py
    # Goals.
    goal_radius_random: float = field(0.5, gt=0.0)
    goal_radius_same_goal: float = field(1.0, gt=0.0)
    start_z: tuple[float, float] = field((1.0, 3.0), ge=0.0)
    same_goal_z: tuple[float, float] = field((1.5, 3.0), ge=0.0)
    start_jitter: float = field(0.1, ge=0.0)
    # Noise (stochastic mode only).
    thrust_noise_theta: float = field(0.15, ge=0.0)
    thrust_noise_sigma: float = field(0.01, ge=0.0)
    pos_noise: float = field(0.005, ge=0.0)
    vel_noise: float = field(0.01, ge=0.0)
    gyro_noise: float = field(0.000175, ge=0.0)
    # Reward.
    collision_penalty: float = field(5.0, ge=0.0)
    proximity_penalty: float = field(4.0 * 0.01, ge=0.0)
    reward_clip: float = field(10.0, gt=0.0)
    # Progress shaping (our addition, 0 = the reference reward): + progress_reward * (|p - g|
    # before the step - |p - g| after it), metres gained toward the goal. It pays for speed toward
    # the goal at once instead of through the critic. It is the potential-based shaping of Ng et
    # al. (1999) with potential -k |p - g| (which leaves the optimal policy unchanged) plus an
    # extra distance cost (1 - gamma) k |p - g|; the metrics do not see it.
    progress_reward: float = field(0.0, ge=0.0)
    # Goal bonus (our addition, 0 = off): + goal_bonus per step while within the scenario's goal
    # radius, the region the success metric counts; it pays for holding the goal, not for
    # passing through it.
    goal_bonus: float = field(0.0, ge=0.0)
    # Goal precision (our addition, 0 = off): + goal_precision * (1 - |p - g| / radius)^+, the
    # same in every scenario. The flat bonus above has no slope inside or outside its radius;
    # with it alone, 15% of o_random drones learnt to stop 0.5-0.9 m from their own goal, just
    # outside the 0.5 m radius of `o_random` (the shared goal's radius is 1 m, and the policy
    # cannot see the scenario). This pays for every cm closer.
    goal_precision: float = field(0.0, ge=0.0)
    goal_precision_radius: float = field(1.0, gt=0.0)
    # Obstacle proximity penalty (our addition, 0 = off; ramped like the collision penalties):
    # - obstacle_proximity_penalty * (1 - gap / obstacle_proximity_zone) per step while the gap
    # between the drone's body (arm radius) and the nearest column surface is below the zone:
    # the column analogue of the reference's drone-drone proximity penalty, a warning before
    # the -5.
    obstacle_proximity_penalty: float = field(0.0, ge=0.0)
    obstacle_proximity_zone: float = field(0.15, gt=0.0)
    # Room contacts (our addition, 0 = off; ramped like the collision penalties): -room_penalty
    # per new floor contact and per new wall or ceiling contact. The reference charges only
    # 0.005 per step on the floor and nothing for a wall, and the metrics count neither; but a
    # wall contact throws the drone down at speed and most drones that end far from their goal
    # touched the floor or a wall first (docs/training-log.md's diagnostics).
    room_penalty: float = field(0.0, ge=0.0)
    # Downwash (on in the reference's obstacle runs): a drone up to downwash_depth below another
    # along its body z axis and within downwash_radius of that axis is pushed down.
    downwash: bool = True
    downwash_radius: float = field(0.1, gt=0.0)
    downwash_depth: float = field(0.7, gt=0.0)
    # Collision responses.
    floor_friction: float = field(0.6, ge=0.0)  # the reference's mu
    vehicle: VehicleParams = dataclasses.field(default_factory=VehicleParams)

    def __post_init__(self) -> None:
        self.validate()

    # ---- derived, static quantities -------------------------------------------------------
    @property
    def grid_side(self) -> int:
        return int(round(self.obstacle_area / self.cell_size))

    @property
    def n_cells(self) -> int:
        return self.grid_side**2

    @property
    def n_obstacles(self) -> int:
        # int() truncation as the reference: 20% of 64 cells -> 12, 80% -> 51.
        return int(self.n_cells * self.obstacle_density + 1e-9)

    @property
    def obstacle_radius(self) -> float:
        return self.obstacle_diameter / 2.0

    @property
    def policy_dt(self) -> float:
        return self.sim_dt * self.sim_substeps

    @property
    def obs_size(self) -> int:
        return 19 + 6 * self.n_neighbours + 9

    def counted(self, t):
        """Whether the metrics count the events of the policy step that starts at step `t`
        (0-based; an int or an int array): the reference ignores collisions in the first 1.5 s,
        steps 0 to `grace_steps - 1`. The one place the grace rule is written."""
        return t >= self.grace_steps

    def validate(self) -> None:
        def fail(name: str, why: str) -> None:
            raise ConfigError(f"EnvConfig.{name}: {why}")

        check(self)  # every field's type and bounds; below, what holds across fields
        gap = self.cell_size - self.obstacle_diameter
        if gap <= 2.0 * self.vehicle.arm:
            fail(
                "obstacle_diameter",
                f"{self.obstacle_diameter} m leaves a gap of {gap:.3f} m between neighbouring "
                f"columns, not more than a drone's width {2 * self.vehicle.arm:.3f} m",
            )
        if self.obstacle_area > min(self.room_size[0], self.room_size[1]):
            fail("obstacle_area", f"{self.obstacle_area} m does not fit in {self.room_size}")
        if self.grid_side < 1 or abs(self.grid_side * self.cell_size - self.obstacle_area) > 1e-6:
            fail("obstacle_area", "must be a positive multiple of cell_size")
        free = self.n_cells - self.n_obstacles
        if self.n_drones > free:
            fail(
                "n_drones",
                f"{self.n_drones} drones need distinct start cells but only {free} of "
                f"{self.n_cells} cells are free at density {self.obstacle_density}",
            )
        for name in ("start_z", "same_goal_z"):
            lo, hi = getattr(self, name)
            if lo > hi or hi > self.room_size[2]:
                fail(name, f"({lo}, {hi}) must be a range of heights inside the room "
                     f"(0 to {self.room_size[2]} m)")
        if not self.scenarios:
            fail("scenarios", f"must be a non-empty subset of {SCENARIOS}")

    # ---- (de)serialisation ----------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2, sort_keys=True)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> EnvConfig:
        d = dict(d)
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ConfigError(f"EnvConfig: unknown field(s) {sorted(unknown)}")
        if isinstance(d.get("vehicle"), dict):  # JSON lists back to the tuples hashing needs
            d["vehicle"] = VehicleParams(**{
                k: tuple(map(tuple, x)) if k == "motor_signs" else
                (tuple(x) if isinstance(x, list) else x) for k, x in d["vehicle"].items()})
        for k in ("room_size", "scenarios", "start_z", "same_goal_z"):
            if k in d and isinstance(d[k], list):
                d[k] = tuple(d[k])
        return cls(**d)
