"""The package's version, in one place: pyproject.toml reads it (setuptools' dynamic version),
usdlightvol.__version__ and `usdlightvol --version` show it, and the inputs hash holds it."""

VERSION = "0.1.0"
