"""Errors the core raises. Messages name the file or tensor and what is wrong."""


class D3HumanError(Exception):
    """Base class of every error the core raises on purpose."""


class InputError(D3HumanError):
    """User input (a file, folder or parameter) is missing, malformed or inconsistent."""


class ConfigError(D3HumanError):
    """A configuration value or profile is invalid."""


class OptimizationError(D3HumanError):
    """The optimization cannot go on (NaN that persists, empty surface, ...)."""
