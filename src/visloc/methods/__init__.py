"""Localization methods: one registry, one Localizer protocol (see methods/registry.py)."""

from visloc.methods.base import Localizer
from visloc.methods.registry import (
    DEFAULT_METHOD,
    ConfiguredMethod,
    MethodSpec,
    configure,
    get_method,
    methods,
)

__all__ = [
    "DEFAULT_METHOD",
    "ConfiguredMethod",
    "Localizer",
    "MethodSpec",
    "configure",
    "get_method",
    "methods",
]
