"""Localization methods, all behind one Localizer protocol."""

from visloc.methods.base import Localizer, create_localizer

__all__ = ["Localizer", "create_localizer"]
