"""`knots simulate`: write a simulated survey bundle with ground truth."""

from app.cli.base import cli  # noqa: F401
