"""The map database: engines, schema and repository. The only package that talks to the
database."""

from visloc.store.engine import has_password, masked_url
from visloc.store.records import FeatureCache, MapData, StoredImage, StoredPlace
from visloc.store.repository import MapStore

__all__ = [
    "FeatureCache",
    "MapData",
    "MapStore",
    "StoredImage",
    "StoredPlace",
    "has_password",
    "masked_url",
]
