"""exotraj: trajectory prediction (one-step flow matching) and MPC torque for hip exoskeletons."""

__version__ = "0.1.0"
