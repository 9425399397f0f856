"""ilc-companion: Iterative Learning Control companion for quadrotors with a closed autopilot."""

__version__ = "0.1.0"
