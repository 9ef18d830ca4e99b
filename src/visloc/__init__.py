"""visloc: indoor visual localization from camera images."""

__version__ = "0.1.0"
