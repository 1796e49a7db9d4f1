"""Engine commands: transfer, autolabel, evaluate, calibrate, bench."""

from app.cli.base import cli  # noqa: F401
