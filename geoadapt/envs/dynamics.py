"""Car dynamics shared by the single and the vectorised CarGoal.

The car is one pymunk rigid body (the chassis). Each 50 Hz physics step we compute the tyre forces of a
bicycle model (one front and one rear axle) from the body's state and the driver's inputs, write them to
the body as a world-frame force and a torque, and let pymunk integrate. The model follows the spirit of
Gymnasium's ``box2d/car_dynamics.py``:

* rate-limited steering of the front wheels (the steering angle is part of the state),
* engine force with throttle on the rear axle (no reverse gear), brakes on both axles,
* an actuator between the driver's (clipped) command and the car: a steering gain and offset (a mirrored or
  biased steering rack) and a throttle gain (a weaker or stronger engine), see :class:`CarParams`,
* tyre grip: each axle's lateral force opposes its lateral slip velocity, and the axle's total force is
  capped by a friction circle ``mu * normal_load``; past it the tyre slides, so the car skids, drifts and
  understeers when asked to turn too fast or to accelerate hard while turning,
* rolling resistance and quadratic air drag, and the momentum of a 1000 kg body.

The same function serves one car (Python floats, the ``math`` module) and many cars at once (NumPy arrays),
selected by the ``xp`` namespace argument, so both environments share one definition of the physics.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from types import SimpleNamespace
from typing import Any

import numpy as np


@dataclass(frozen=True)
class CarParams:
    """Physical parameters of the car. Any of them can be overridden through ``gymnasium.make`` kwargs.

    The last three fields are the actuator, acting on the executed command (the action after it is clipped into
    the action box, so the policy's action space is unchanged):

    * ``steer_gain`` and ``steer_offset``: the front wheels turn towards the angle
      ``clip(steer_gain * command * max_steer + steer_offset, -max_steer, max_steer)`` (radians) instead of
      ``command * max_steer``. ``steer_gain = -1`` mirrors the steering (full left command, full right lock);
      ``steer_offset`` biases it (a mis-aligned rack: the wheels sit at ``steer_offset`` for a straight
      command). The mechanical lock ``max_steer`` still bounds the wheels, so a biased or amplified command
      saturates there.
    * ``throttle_gain``: the rear axle's drive force is ``throttle_gain * gas * engine_force`` (not capped at
      ``engine_force``: a gain above 1 is a stronger engine).

    At their defaults (1, 0, 1) every operation they add is exact: ``x * 1.0 == x``; ``x + 0.0 == x`` except that a
    target of ``-0.0`` becomes ``+0.0``, which moves the wheels by exactly the same step; and a clip into the lock
    the target is already in. So the default dynamics are bit-identical to a car without an actuator model.
    """

    mass: float = 1000.0  # kg
    length: float = 4.2  # m, body length (for the moment of inertia and rendering)
    width: float = 1.8  # m
    front_axle: float = 1.3  # m, centre of mass to front axle
    rear_axle: float = 1.3  # m, centre of mass to rear axle
    engine_force: float = 5000.0  # N at full throttle, on the rear axle
    brake_force: float = 9000.0  # N at full brake, split by ``brake_bias``
    brake_bias: float = 0.6  # fraction of braking on the front axle
    max_steer: float = 0.6  # rad, front-wheel angle at full lock
    steer_rate: float = 2.5  # rad/s, how fast the front wheels can turn
    cornering_stiffness: float = 12000.0  # N per m/s of lateral slip velocity, per axle
    friction: float = 1.0  # tyre-road friction coefficient mu (friction circle radius = mu * load)
    rolling_resistance: float = 80.0  # N per m/s of forward speed, per axle
    air_drag: float = 4.0  # N per (m/s)^2
    gravity: float = 9.81  # m/s^2
    steer_gain: float = 1.0  # front-wheel target = steer_gain * command * max_steer + steer_offset (any sign)
    steer_offset: float = 0.0  # rad, added to the front-wheel target angle; |steer_offset| <= max_steer
    throttle_gain: float = 1.0  # drive force = throttle_gain * gas * engine_force (>= 0)

    @property
    def moment(self) -> float:
        return self.mass * (self.length**2 + self.width**2) / 12.0

    @property
    def wheelbase(self) -> float:
        return self.front_axle + self.rear_axle

    def axle_loads(self) -> tuple[float, float]:
        """Static normal loads (N) on the front and rear axles."""
        weight = self.mass * self.gravity
        return weight * self.rear_axle / self.wheelbase, weight * self.front_axle / self.wheelbase

    @classmethod
    def from_overrides(cls, overrides: dict[str, Any] | None) -> CarParams:
        overrides = dict(overrides or {})
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(overrides) - known)
        if unknown:
            raise ValueError(f"unknown car parameter(s): {', '.join(unknown)} (known: {', '.join(sorted(known))})")
        params = cls(**{k: float(v) for k, v in overrides.items()})
        for f in fields(cls):
            value = getattr(params, f.name)
            if f.name in _SIGNED:
                if not math.isfinite(value) or abs(value) > 1e9:
                    raise ValueError(f"car parameter {f.name} must be finite, got {value}")
            elif not math.isfinite(value) or (value < 0 and f.name != "brake_bias") or value > 1e9:
                raise ValueError(f"car parameter {f.name} must be finite and non-negative, got {value}")
        if abs(params.steer_offset) > params.max_steer:
            raise ValueError(f"car parameter steer_offset must be within +-max_steer ({params.max_steer}), "
                             f"got {params.steer_offset}")
        if not 0.0 <= params.brake_bias <= 1.0:
            raise ValueError(f"car parameter brake_bias must be in [0, 1], got {params.brake_bias}")
        if params.mass <= 0 or params.wheelbase <= 0:
            raise ValueError("car parameters mass and front_axle + rear_axle must be positive")
        return params


#: Fields that may be negative.
_SIGNED = frozenset({"steer_gain", "steer_offset"})


def _scalar_clip(x: float, lo: float, hi: float) -> float:
    return lo if x < lo else hi if x > hi else x


#: Operations on one car (Python floats): far cheaper than NumPy on size-1 arrays.
SCALAR_OPS = SimpleNamespace(
    cos=math.cos, sin=math.sin, sqrt=math.sqrt, clip=_scalar_clip, minimum=min, maximum=max, abs=abs
)
#: Operations on many cars (NumPy arrays of shape ``(n,)``).
ARRAY_OPS = SimpleNamespace(
    cos=np.cos, sin=np.sin, sqrt=np.sqrt, clip=np.clip, minimum=np.minimum, maximum=np.maximum, abs=np.abs
)


def steer_towards(xp: Any, steer: Any, command: Any, p: CarParams, dt: float) -> Any:
    """Move the front-wheel angle towards the actuator's target for ``command`` in [-1, 1] (``command * max_steer``
    through the steering gain and offset, within the lock: :class:`CarParams`) at most ``steer_rate * dt``."""
    step = p.steer_rate * dt
    # (command * gain) * max_steer: with gain 1 and offset 0 this is exactly command * max_steer, already in the lock.
    target = xp.clip(command * p.steer_gain * p.max_steer + p.steer_offset, -p.max_steer, p.max_steer)
    return steer + xp.clip(target - steer, -step, step)


def chassis_forces(
    xp: Any, angle: Any, vx: Any, vy: Any, omega: Any, steer: Any, gas: Any, brake: Any, p: CarParams
) -> tuple[Any, Any, Any]:
    """World-frame force ``(fx, fy)`` and torque on the chassis from tyres and drag.

    ``angle`` is the heading, ``(vx, vy)`` the world-frame velocity of the centre of mass, ``omega`` the yaw
    rate, ``steer`` the front-wheel angle, ``gas`` and ``brake`` in [0, 1] (the gas through ``throttle_gain``).
    """
    c, s = xp.cos(angle), xp.sin(angle)
    # Velocity in the car frame: u forward, w to the left.
    u = c * vx + s * vy
    w = -s * vx + c * vy
    load_front, load_rear = p.axle_loads()

    # Front axle: its contact point moves at (u, w + omega * a); express that in the wheel frame.
    cs, ss = xp.cos(steer), xp.sin(steer)
    w_front = w + omega * p.front_axle
    u_wheel = cs * u + ss * w_front
    w_wheel = -ss * u + cs * w_front
    # A smooth sign of the wheel's rolling speed, so brakes and rolling resistance stop without chatter.
    brake_dir_f = xp.clip(u_wheel * 2.0, -1.0, 1.0)
    long_f = -(brake * p.brake_force * p.brake_bias) * brake_dir_f - p.rolling_resistance * u_wheel
    lat_f = -p.cornering_stiffness * w_wheel
    # Friction circle: past mu * load the tyre slides and transmits only the capped force.
    total_f = xp.sqrt(long_f * long_f + lat_f * lat_f)
    scale_f = xp.minimum(1.0, p.friction * load_front / xp.maximum(total_f, 1e-9))
    long_f, lat_f = long_f * scale_f, lat_f * scale_f
    # Back to the car frame.
    fu_front = cs * long_f - ss * lat_f
    fw_front = ss * long_f + cs * lat_f

    # Rear axle: not steered; contact point moves at (u, w - omega * b).
    w_rear = w - omega * p.rear_axle
    brake_dir_r = xp.clip(u * 2.0, -1.0, 1.0)
    long_r = gas * p.throttle_gain * p.engine_force - (brake * p.brake_force * (1.0 - p.brake_bias)) * brake_dir_r
    long_r = long_r - p.rolling_resistance * u
    lat_r = -p.cornering_stiffness * w_rear
    total_r = xp.sqrt(long_r * long_r + lat_r * lat_r)
    scale_r = xp.minimum(1.0, p.friction * load_rear / xp.maximum(total_r, 1e-9))
    long_r, lat_r = long_r * scale_r, lat_r * scale_r

    # Sum in the car frame, add air drag, rotate to the world frame.
    fu = fu_front + long_r
    fw = fw_front + lat_r
    torque = p.front_axle * fw_front - p.rear_axle * lat_r
    speed = xp.sqrt(vx * vx + vy * vy)
    fx = c * fu - s * fw - p.air_drag * speed * vx
    fy = s * fu + c * fw - p.air_drag * speed * vy
    return fx, fy, torque
