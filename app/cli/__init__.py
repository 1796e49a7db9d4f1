"""Command-line interface: `knots <command>`. Heavy libraries are imported inside commands."""

from app.cli import data, engine, formats, server, simulate  # noqa: F401  (each module registers its commands)
from app.cli.base import cli


def main() -> None:
    cli()
