"""The package version, in one place: the package, pyproject.toml and every run folder read it here."""

__version__ = "0.1.0"
