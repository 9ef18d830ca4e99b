"""The method registry: one entry per localization method.

A :class:`MethodSpec` names a method and holds everything about it: its description, its own
typed options (only the sections it uses), the factory of its Localizer, and its Indexer (the
build-time stage that makes its artefact) where it has one. ``visloc methods`` prints from
here, ``--set`` is checked against the chosen method's options, and ``map index`` /
``map build --method`` run its indexer.

Adding a method: one module under ``visloc/methods/`` that defines its options, localizer (and
indexer) and a ``METHODS`` list of specs, plus one line in :func:`_builtin_modules`.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from importlib import import_module
from typing import Any, Generic

from visloc.config import apply_overrides, config_assignments, option_names
from visloc.errors import OptionError
from visloc.features.options import EXTRACTOR
from visloc.methods.base import Localizer, OptionsT
from visloc.methods.indexing import Indexer

#: The method a user gets without choosing one.
DEFAULT_METHOD = "visloc"


@dataclass(frozen=True)
class MethodSpec(Generic[OptionsT]):
    """One localization method, generic in its options' type."""

    name: str
    description: str
    #: The method's options with their defaults (a frozen dataclass of sections).
    options: OptionsT
    #: Builds the Localizer from the method's name and options.
    localizer: Callable[[str, OptionsT], Localizer[OptionsT]]
    #: The build-time stage, where the method needs an artefact on the map (its own options).
    indexer: Indexer[Any] | None = None
    #: The stored arrays it localizes from (keys of ``MapStore.stored_bytes``).
    uses: tuple[str, ...] = ("keypoints", "descriptors")
    #: The seed method this one reproduces, or "" for visloc's own.
    reproduces: str = ""

    @property
    def extractors(self) -> tuple[str, ...]:
        """The local features the method works with (its localizer's ``extractors``)."""
        return tuple(getattr(self.localizer, "extractors", (EXTRACTOR,)))

    @property
    def runs_on_cluster(self) -> bool:
        """Whether the method's work can run on a Ray cluster (its localizer says)."""
        return bool(getattr(self.localizer, "runs_on_cluster", False))

    def configure(self, assignments: list[str] | None = None) -> OptionsT:
        """The method's options with ``section.field=value`` overrides applied and checked."""
        try:
            return apply_overrides(self.options, assignments or [])
        except OptionError as exc:
            raise OptionError(f"method {self.name}: {exc}") from None

    def create(self, options: OptionsT | None = None) -> Localizer[OptionsT]:
        """A Localizer for this method (default options when none are given)."""
        return self.localizer(self.name, self.options if options is None else options)

    def map_bytes(self, stored: dict[str, int]) -> int:
        """Bytes of a map's stored arrays the method localizes from."""
        return sum(stored.get(key, 0) for key in self.uses)

    def describe(self) -> dict[str, Any]:
        """Name, description, options and index as plain JSON types."""
        return {
            "name": self.name,
            "description": self.description,
            "reproduces": self.reproduces,
            "options": dataclasses.asdict(self.options),  # type: ignore[call-overload]  # a dataclass
            "index": None
            if self.indexer is None
            else {"key": self.indexer.key, "options": dataclasses.asdict(self.indexer.options)},
        }


def _builtin_modules() -> list[str]:
    # One line per method module.
    return [
        "visloc.methods.placevote",
        "visloc.methods.node_matching",
        "visloc.methods.hierarchical",
        "visloc.methods.compact",
        "visloc.methods.asift3d",
    ]


_REGISTRY: dict[str, MethodSpec[Any]] = {}


def methods() -> dict[str, MethodSpec[Any]]:
    """Every registered method by name, the default first."""
    if not _REGISTRY:
        for module in _builtin_modules():
            for spec in import_module(module).METHODS:
                register(spec)
    return _REGISTRY


def register(spec: MethodSpec[Any]) -> None:
    """Add a method (a name may be registered once)."""
    if spec.name in _REGISTRY:
        raise ValueError(f"method {spec.name!r} is registered twice")
    _REGISTRY[spec.name] = spec


def get_method(name: str) -> MethodSpec[Any]:
    """The named method, or an OptionError listing the valid names."""
    known = methods()
    if name not in known:
        shown = name if len(name) <= 40 else name[:40] + "..."
        raise OptionError(f"unknown method {shown!r}; choose one of {', '.join(known)}")
    return known[name]


@dataclass(frozen=True)
class ConfiguredMethod(Generic[OptionsT]):
    """A method and the options a user chose for it."""

    spec: MethodSpec[OptionsT]
    options: OptionsT

    @property
    def name(self) -> str:
        """The method's name."""
        return self.spec.name

    def create(self) -> Localizer[OptionsT]:
        """Its Localizer."""
        return self.spec.create(self.options)


def configure(
    name: str, assignments: list[str] | None = None, config: dict[str, Any] | None = None
) -> ConfiguredMethod[Any]:
    """A method with options from a config mapping then ``--set`` assignments, checked.

    A config mapping may hold ``methods.<name>`` tables (one per method) or, for a single
    method, its sections at the top level.
    """
    spec = get_method(name)
    from_file: list[str] = []
    if config:
        table = config.get("methods", {}).get(name, {}) if "methods" in config else config
        from_file = config_assignments(table)
    return ConfiguredMethod(spec, spec.configure([*from_file, *(assignments or [])]))


def settable(name: str) -> list[str]:
    """Every ``section.field`` a method's ``--set`` accepts."""
    return option_names(get_method(name).options)
