"""Typed errors. Every message names the offending field and value."""


class WbcError(Exception):
    """Base class of every error raised by wbc."""


class ConfigError(WbcError, ValueError):
    """A robot, obstacle, hardware or scenario file is malformed (names the file, entry and field)."""


class InputError(WbcError, ValueError):
    """A run-time input (configuration, target, command) is invalid (names the field and the value)."""


class LinkError(WbcError, RuntimeError):
    """The link to the hardware is lost or unusable (port gone, device not answering); names port and device."""
