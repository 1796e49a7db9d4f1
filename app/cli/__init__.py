"""Command-line interface: `knots <command>`. Heavy libraries are imported inside commands."""

from app.cli import data, engine, formats, server, simulate, users  # noqa: F401  (modules register commands)
from app.cli.base import cli


def main() -> None:
    cli()
