"""The package version (what run directories record)."""

__version__ = "0.1.0"
