"""The package version, in one place (the chunk stores record it)."""

__version__ = "0.1.0"
