"""Command-line interface: ``hexcal COMMAND ...`` (see ``hexcal --help``)."""

from .app import cli, main

__all__ = ["cli", "main"]
