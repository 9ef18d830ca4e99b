"""The map database: schema and repository. The only package that talks to the database."""

from visloc.store.repository import MapData, MapStore, StoredImage, StoredPlace

__all__ = ["MapData", "MapStore", "StoredImage", "StoredPlace"]
