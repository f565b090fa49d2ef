"""Procedural body motions as per-frame joint local transforms, and LBS to pose the body.

A motion is a function of time giving per-joint rotation angles (about x, y, z in the joint's
bind-pose frame, composed Ry @ Rx @ Rz) plus a root translation and yaw. Every motion starts
at the bind pose and blends into its movement over `blend_in` seconds, so a garment draped on
the bind pose is a valid first frame for a cloth simulation.

Local transform of joint j: T(bind offset) @ R_bind @ R(angles) (the root also gets its
translation and yaw in world space). Axes, for the bind pose (+Y up, facing +Z, left = +X):
leg forward = negative x-rotation of the thigh, knee bend = positive x-rotation of the calf,
left arm up = positive z-rotation of upperarm_l (negative for the right arm).
"""
from __future__ import annotations

import dataclasses

import numpy as np

from . import skinning
from .mannequin import BIND_POSITIONS, JOINT, PARENTS, bind_pose_local_transforms
from .skinning import pose_vertices, skin_vertices, skinning_matrices, world_transforms  # noqa: F401

MOTIONS = ("walk", "spin", "fast_spin", "jump", "sit", "arm_raise", "idle")


@dataclasses.dataclass
class Motion:
    name: str
    fps: float
    local_transforms: np.ndarray  # (N, J, 4, 4)
    params: dict

    @property
    def num_frames(self) -> int:
        return len(self.local_transforms)

    def world_transforms(self) -> np.ndarray:
        return skinning.world_transforms(self.local_transforms, PARENTS)


def _smoothstep(x):
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def _smoothstep_integral(x):
    """Integral of smoothstep from 0 to x (for a yaw whose rate ramps up smoothly)."""
    xc = np.clip(x, 0.0, 1.0)
    return np.where(x < 1.0, xc ** 3 - 0.5 * xc ** 4, 0.5 + (x - 1.0))


def make_motion(name: str, num_frames: int, fps: float = 25.0, *, rest_local: np.ndarray | None = None,
                blend_in: float = 0.3, **params) -> Motion:
    """Joint local transforms (num_frames, J, 4, 4) for a named motion.

    name: walk (speed m/s, cadence steps/s), spin / fast_spin (turns_per_second, default 1.25
    and 2.0), jump (height m), sit (duration s; the seat height follows from the thighs), arm_raise (degrees above the bind pose),
    idle (breathing sway). `rest_local` is the rig's bind-pose local transforms (defaults to
    the standard mannequin's); pass the interpenetrating variant's so its closed legs/arms
    stay closed.
    """
    if name not in MOTIONS:
        raise ValueError(f"unknown motion {name!r}; known: {', '.join(MOTIONS)}")
    t = np.arange(num_frames) / float(fps)
    J = len(PARENTS)
    angles = np.zeros((num_frames, J, 3))
    root_offset = np.zeros((num_frames, 3))  # world translation added to the pelvis
    yaw = np.zeros(num_frames)
    ramp = _smoothstep(t / blend_in) if blend_in > 0 else np.ones_like(t)
    used = dict(params)

    def set_angle(joint, axis, values):
        angles[:, JOINT[joint], "xyz".index(axis)] = values

    if name == "walk":
        speed = used.setdefault("speed", 0.5)
        cadence = used.setdefault("cadence", 1.8)  # steps per second; a gait cycle is 2 steps
        phase = 2 * np.pi * (cadence / 2) * t
        swing = np.radians(24) * np.sin(phase)
        for side, sign in (("l", 1.0), ("r", -1.0)):
            set_angle(f"thigh_{side}", "x", -sign * swing * ramp)
            # The knee bends most while its leg swings forward (phase of the thigh's velocity).
            knee = np.radians(32) * np.maximum(0.0, np.sin(phase + (0 if sign > 0 else np.pi) + np.pi / 2)) ** 1.5
            set_angle(f"calf_{side}", "x", knee * ramp)
            set_angle(f"foot_{side}", "x", -0.3 * knee * ramp)
            set_angle(f"upperarm_{side}", "x", sign * np.radians(18) * np.sin(phase) * ramp)
            set_angle(f"lowerarm_{side}", "x", -np.radians(12) * ramp)
        set_angle("spine_02", "y", np.radians(5) * np.sin(phase) * ramp)
        # The speed ramps up with the blend-in: distance = speed * integral of the ramp.
        root_offset[:, 2] = speed * (blend_in * _smoothstep_integral(t / blend_in) if blend_in > 0 else t)
        root_offset[:, 1] = -0.015 * (1 - np.cos(2 * phase)) * 0.5 * ramp
    elif name in ("spin", "fast_spin"):
        rate = used.setdefault("turns_per_second", 1.25 if name == "spin" else 2.0)
        # The yaw rate ramps up from 0 over blend_in (the body starts at rest), then stays at
        # `rate` turns per second.
        ramped = blend_in * _smoothstep_integral(t / blend_in) if blend_in > 0 else t
        yaw = 2 * np.pi * rate * ramped
        # Arms out a little for a normal spin; tucked in for the fast one, as dancers do.
        arms = np.radians(20 if name == "spin" else -35)
        for side, sign in (("l", 1.0), ("r", -1.0)):
            set_angle(f"upperarm_{side}", "z", sign * arms * ramp)
            set_angle(f"lowerarm_{side}", "y", -sign * np.radians(15) * ramp)
        set_angle("spine_01", "x", np.radians(3) * ramp)
    elif name == "jump":
        height = used.setdefault("height", 0.22)
        start = used.setdefault("crouch_at", 0.35)
        g = 9.81
        flight = 2 * np.sqrt(2 * height / g)
        takeoff = start + 0.35
        crouch_in = _smoothstep((t - start) / 0.35)
        crouch_out = 1 - _smoothstep((t - takeoff + 0.08) / 0.08)
        land = _smoothstep((t - takeoff - flight) / 0.08) * (1 - _smoothstep((t - takeoff - flight - 0.1) / 0.3))
        crouch = crouch_in * crouch_out + land
        in_air = (t > takeoff) & (t < takeoff + flight)
        root_offset[:, 1] = np.where(in_air, (t - takeoff) * (np.sqrt(2 * g * height) - 0.5 * g * (t - takeoff)), 0.0)
        root_offset[:, 1] -= 0.16 * crouch
        for side, sign in (("l", 1.0), ("r", -1.0)):
            set_angle(f"thigh_{side}", "x", -np.radians(45) * crouch)
            set_angle(f"calf_{side}", "x", np.radians(80) * crouch)
            set_angle(f"foot_{side}", "x", -np.radians(35) * crouch + np.radians(25) * in_air)
            set_angle(f"upperarm_{side}", "x", np.radians(35) * crouch - np.radians(40) * in_air)
        set_angle("spine_01", "x", np.radians(20) * crouch)
    elif name == "sit":
        duration = used.setdefault("duration", 1.2)
        hip_angle = np.radians(90) * _smoothstep((t - 0.2) / duration)
        for side in ("l", "r"):
            set_angle(f"thigh_{side}", "x", -hip_angle)
            set_angle(f"calf_{side}", "x", hip_angle)  # shins stay vertical
        set_angle("spine_01", "x", np.radians(12) * np.sin(hip_angle * 2) + np.radians(5) * hip_angle / (np.pi / 2))
        # Move the pelvis so the feet stay put: the knee swings forward by R k - k (k = the
        # thigh bone), the shin keeps its direction, so the hips move by k - R k.
        thigh = BIND_POSITIONS[JOINT["calf_l"]] - BIND_POSITIONS[JOINT["thigh_l"]]
        root_offset[:] = thigh - skinning.rotation_x(-hip_angle) @ thigh
    elif name == "arm_raise":
        amount = np.radians(used.setdefault("degrees", 120.0))
        duration = used.setdefault("duration", 1.0)
        s = _smoothstep((t - 0.1) / duration)
        set_angle("upperarm_l", "z", amount * s)
        set_angle("upperarm_r", "z", -amount * s)
        set_angle("clavicle_l", "z", np.radians(10) * s)
        set_angle("clavicle_r", "z", -np.radians(10) * s)
    elif name == "idle":
        set_angle("spine_02", "x", np.radians(2) * np.sin(2 * np.pi * 0.3 * t))
    rest = bind_pose_local_transforms() if rest_local is None else np.asarray(rest_local, np.float64)
    local = np.repeat(rest[None], num_frames, axis=0)
    local[..., :3, :3] = rest[None, :, :3, :3] @ skinning.euler_yxz(angles)
    root = JOINT["pelvis"]
    local[:, root, :3, :3] = skinning.rotation_y(yaw) @ local[:, root, :3, :3]
    local[:, root, :3, 3] = rest[root, :3, 3] + root_offset
    used.update(blend_in=blend_in)
    return Motion(name, float(fps), local, used)




def yaw_turns_per_second(world_or_local: np.ndarray, fps: float, joint: int = 0) -> np.ndarray:
    """Per-frame yaw rate (turns/s) of a joint, measured from its transforms (N, J, 4, 4).

    Uses the joint's forward axis (+Z) projected on the ground plane, unwrapped over frames.
    """
    forward = world_or_local[:, joint, :3, 2]
    heading = np.unwrap(np.arctan2(forward[:, 0], forward[:, 2]))
    return np.diff(heading) * fps / (2 * np.pi)
