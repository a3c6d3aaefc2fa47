"""User-facing errors. The CLI prints these as one clear line (no traceback)."""


class ExotrajError(Exception):
    """A problem with the user's input (file, column, value, option): says what and where."""


class DataError(ExotrajError):
    """A recording or dataset could not be read as expected."""


class ConfigError(ExotrajError):
    """A configuration value is invalid."""
