"""Run a controller "as on a wearer" over a recorded trajectory (SPEC section 4).

The MPC's model has no human in it, so closing it on itself says nothing (it does not track);
on a wearer the leg moves by itself and each tick starts from the MEASURED state. So here, at
tick t: state = recorded state t, reference = ``references[t]``, apply u_0, keep nothing else.
Pure array maths: no model, no loop thread, no data reader.
"""

from __future__ import annotations

from typing import Callable

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

from exotraj.control.controller import Controller
from exotraj.errors import ConfigError


def future_windows(targets: np.ndarray, n_ref: int) -> np.ndarray:
    """The true future as references: ``out[t, k] = targets[t + k]``, shape (T - n_ref + 1, n_ref, 4) (a view)."""
    targets = np.asarray(targets, dtype=float)
    if targets.ndim != 2 or targets.shape[1] != 4:
        raise ConfigError(f"targets must be (T, 4) [angle_l, angle_r, vel_l, vel_r], got {targets.shape}")
    if len(targets) < n_ref:
        raise ConfigError(f"trajectory of {len(targets)} steps is shorter than the {n_ref} reference steps")
    return sliding_window_view(targets, (n_ref, 4))[:, 0]


def replay(controller: Controller, states: np.ndarray, references: np.ndarray,
           progress: Callable[[int], None] | None = None) -> np.ndarray:
    """Torques (T, 2) from ``controller`` at each recorded state (T, 4) with references (T, n_ref, 4)."""
    states = np.asarray(states, dtype=float)
    if states.ndim != 2 or states.shape[1] != 4:
        raise ConfigError(f"states must be (T, 4), got {states.shape}")
    if references.ndim != 3 or references.shape[0] != len(states) or references.shape[2] != 4:
        raise ConfigError(f"references must be (T={len(states)}, n_ref, 4), got {references.shape}")
    if references.shape[1] < controller.ref_steps:
        raise ConfigError(f"{controller.name} needs {controller.ref_steps} reference steps, got {references.shape[1]}")
    controller.reset()
    out = np.empty((len(states), 2))
    for t in range(len(states)):
        out[t] = controller.step(states[t], references[t])
        if progress is not None and t % 500 == 499:
            progress(500)
    if progress is not None:
        progress(len(states) % 500)
    return out
