"""One exception root for the whole package: catch :class:`HexfaultError` to catch ours."""

from __future__ import annotations


class HexfaultError(Exception):
    """Root of every error raised on purpose by hexfault."""


class DataFormatError(HexfaultError):
    """An input file or table is not in the expected format (message names rows/columns)."""


class BundleError(HexfaultError):
    """A model bundle is missing, corrupted, tampered with, or of an unknown schema version."""


class ConfigError(HexfaultError):
    """A configuration file or command-line flag is invalid."""


class PayloadError(HexfaultError):
    """A message payload cannot be decoded or fails its schema."""
