"""Helpers for the control tests: reproducible MPC cases and a real recording (or a skip)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest


SHARED = Path(__file__).resolve().parents[2].parent / "shared"
HIPEXO = SHARED / "datasets" / "hipexo-kang"


def random_case(rng: np.random.Generator, n_ref: int, dt: float, *, amp=(0.2, 0.8), speed=(4.0, 10.0),
                x0_vel=3.0, x0_ang=0.6):
    """A measured state near a sinusoidal gait-like reference, (4,) and (n_ref, 4)."""
    t = np.arange(n_ref)[:, None] * dt
    a, w, ph = rng.uniform(*amp, 2), rng.uniform(*speed, 2), rng.uniform(0, 2 * np.pi, 2)
    ref = np.c_[a * np.sin(w * t + ph), a * w * np.cos(w * t + ph)]
    x0 = np.r_[rng.uniform(-x0_ang, x0_ang, 2), rng.uniform(-x0_vel, x0_vel, 2)]
    return x0, ref


def load_real_states(max_steps: int = 1200, trial: str = "CCW_ZI_1") -> np.ndarray:
    """(T, 4) [angle_l, angle_r, vel_l, vel_r] of one shared AB01 recording (flexion positive), or skip."""
    f = HIPEXO / "data" / "AB01" / f"{trial}.npy.gz"
    if not f.exists():
        pytest.skip(f"shared hip-exo recordings not found at {f} (needs ../shared next to the repo)")
    import gzip

    a = np.load(gzip.open(f))
    # raw columns: 0/1 hip angle (extension positive), 21/22 device-filtered velocity
    return np.c_[-a[:, 0], -a[:, 1], -a[:, 21], -a[:, 22]][:max_steps]
