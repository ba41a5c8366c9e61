"""RehabLoop: robot-assisted rehabilitation session service."""

__version__ = "0.1.0"
