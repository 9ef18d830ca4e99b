"""The map database: schema and repository. The only package that talks to the database."""

from visloc.store.records import FeatureCache, MapData, StoredImage, StoredPlace
from visloc.store.repository import MapStore, has_password, masked_url

__all__ = [
    "FeatureCache",
    "MapData",
    "MapStore",
    "StoredImage",
    "StoredPlace",
    "has_password",
    "masked_url",
]
