"""Canonical channel names, units and feature presets.

Names follow LocoHub's time-indexed tables, ``<joint>_<motion>_<measurement>_<side>_<unit>``,
with ``l`` / ``r`` as sides for this bilateral device. In the open format, the LocoHub sides
``ipsi`` and ``contra`` are accepted as aliases: ``ipsi`` = left, ``contra`` = right.

Sign convention: hip flexion positive (rad), as in LocoHub.
"""

from __future__ import annotations

SIDES = ("l", "r")

HIP_ANGLE = {s: f"hip_flexion_angle_{s}_rad" for s in SIDES}
HIP_VELOCITY = {s: f"hip_flexion_velocity_{s}_rad_s" for s in SIDES}
HIP_TORQUE = {s: f"hip_flexion_torque_{s}_Nm" for s in SIDES}

# Target trajectory channels, in this order: [angle_l, angle_r, velocity_l, velocity_r].
TARGET_CHANNELS = (HIP_ANGLE["l"], HIP_ANGLE["r"], HIP_VELOCITY["l"], HIP_VELOCITY["r"])


def imu_channels(segment: str) -> list[str]:
    """The six channels of one IMU: accelerometer (m/s^2) and gyroscope (rad/s), axes x, y, z."""
    return [f"{segment}_accel_{a}_m_s2" for a in "xyz"] + [f"{segment}_gyro_{a}_rad_s" for a in "xyz"]


def unit_of(name: str) -> str:
    """Unit from the name's suffix."""
    for suffix, unit in (("_rad_s", "rad/s"), ("_m_s2", "m/s^2"), ("_rad", "rad"), ("_Nm", "N m")):
        if name.endswith(suffix):
            return unit
    return "1"


# Feature presets: model inputs by channel name (SPEC section 1).
FEATURE_PRESETS: dict[str, tuple[str, ...]] = {
    # The paper's layout: 3 IMUs (lower torso, both thighs; 18 channels) + both hip angles = 20.
    "paper-3imu": (HIP_ANGLE["l"], HIP_ANGLE["r"], *imu_channels("pelvis"), *imu_channels("thigh_l"),
                   *imu_channels("thigh_r")),
    # The hipexo-kang layout: one pelvis IMU, both hip angles and the device's (causally)
    # filtered hip velocities = 10.
    "kang-1imu": (HIP_ANGLE["l"], HIP_ANGLE["r"], HIP_VELOCITY["l"], HIP_VELOCITY["r"],
                  *imu_channels("pelvis")),
}

ACTIVITIES = ("stand", "level", "ramp_ascent", "ramp_descent", "stair_ascent", "stair_descent", "run",
              "unknown")
ACTIVITY_CODE = {name: i for i, name in enumerate(ACTIVITIES)}
