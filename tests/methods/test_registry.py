"""The method registry: one entry per method, options checked against that method."""

import dataclasses

import pytest

from visloc.errors import OptionError
from visloc.methods import DEFAULT_METHOD, configure, get_method, methods
from visloc.methods.registry import settable


def test_every_method_is_registered_once_with_its_own_options():
    specs = methods()
    assert DEFAULT_METHOD in specs
    assert {
        "thesis-sift",
        "visloc-exhaustive",
        "hierarchical",
        "hierarchical-global",
        "compact-topological",
        "asift-3d",
        "sift-3d",
    } <= set(specs)
    for name, spec in specs.items():
        assert spec.name == name and spec.description
        assert dataclasses.is_dataclass(spec.options)
        described = spec.describe()
        assert described["options"] == dataclasses.asdict(spec.options)
    # Only the sections a method uses: node matching has no asift or compact options.
    assert not any(
        k.startswith(("asift.", "compact.", "retrieval.")) for k in settable("thesis-sift")
    )
    assert "asift.max_tilt" in settable("asift-3d")
    assert "compact.codebook" in settable("compact-topological")


def test_overrides_are_typed_and_checked_against_the_method():
    options = configure("thesis-sift", ["matching.ratio_squared=0.64", "decision.top_k=3"]).options
    assert options.matching.ratio_squared == 0.64 and options.decision.top_k == 3
    bad = [
        "matching.nope=1",
        "nosection.x=1",
        "matching.rootsift=3",
        "decision.score",
        "decision.top_k=2.5",
        "executor.workers=-5",
        "executor.workers=100000",
        'decision.score="median"',
        "compact.codebook=true",
        "asift.max_tilt=9",
    ]
    for assignment in bad:
        with pytest.raises(OptionError, match="thesis-sift"):
            configure("thesis-sift", [assignment])
    with pytest.raises(OptionError, match="'map', 'estimate'"):
        configure("asift-3d", ["asift.unknown_camera=bogus"])
    with pytest.raises(OptionError, match=r"\[0, 256\]"):
        configure("asift-3d", ["executor.workers=100000"])
    with pytest.raises(OptionError, match="unknown method"):
        get_method("nope")


def test_options_from_a_config_mapping():
    per_method = {"methods": {"thesis-sift": {"decision": {"top_k": 2}}}}
    assert configure("thesis-sift", config=per_method).options.decision.top_k == 2
    assert configure("asift-3d", config=per_method).options.decision.top_k == 5
    flat = {"decision": {"uncertain_below": 3.5}}
    chosen = configure("thesis-sift", ["decision.top_k=4"], config=flat)
    assert chosen.options.decision.uncertain_below == 3.5 and chosen.options.decision.top_k == 4
    with pytest.raises(OptionError):
        configure("thesis-sift", config={"decision": {"nope": 1}})
