"""The feature seam: local features by the name a map stores."""

import pytest

from visloc.errors import IncompatibleMapError, OptionError
from visloc.features.options import FeatureSettings, OrbOptions
from visloc.features.registry import feature_names, local_feature


def test_every_registered_feature_is_found_by_its_own_name():
    assert feature_names()[0] == "sift" and "orb-teblid" in feature_names()
    for name in feature_names():
        feature = local_feature(name)
        assert feature.name == name and hasattr(FeatureSettings(), feature.section)


def test_an_unknown_feature_names_the_known_ones():
    with pytest.raises(OptionError, match="unknown local feature 'surf'; choose one of sift, orb"):
        local_feature("surf")


def test_a_ratio_means_the_same_test_on_every_feature():
    # Options give squared ratios of the descriptor's own distance: RootSIFT's unit rows are
    # compared by that distance squared, binary ones by the Hamming distance itself.
    assert local_feature("sift").row_ratio(0.64) == pytest.approx(0.64)
    assert local_feature("orb-teblid").row_ratio(0.64) == pytest.approx(0.8)


def test_stored_settings_name_their_feature_and_its_floor():
    orb = FeatureSettings(extractor="orb-teblid", orb=OrbOptions(min_features=40))
    assert FeatureSettings.from_dict(orb.to_dict()) == orb
    assert orb.min_features == 40 and FeatureSettings().min_features == 25
    older = FeatureSettings().to_dict()
    del older["orb"], older["extractor"]
    assert FeatureSettings.from_dict(older) == FeatureSettings()
    with pytest.raises(IncompatibleMapError, match="rebuild the map"):
        FeatureSettings.from_dict(FeatureSettings().to_dict() | {"extractor": "surf"})
