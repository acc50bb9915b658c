"""The toolkit's version (one place; the package and every output file carry it)."""

__version__ = "0.1.0"
