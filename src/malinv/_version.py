"""malinv's version, in one place (the package, the CLI, batch keys, pyproject)."""

__version__ = "0.2.0"
