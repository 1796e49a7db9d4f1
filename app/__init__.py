"""KnOTS Studio: optical-to-sonar auto-labelling, review and training sets."""

__version__ = "0.1.0"
