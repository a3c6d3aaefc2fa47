"""CLI command groups, one module each (see :mod:`exotraj.cli`)."""
