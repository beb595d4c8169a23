"""A user's own airspace: map files (GeoJSON) read, projected to metres and validated."""

from jaxuam.maps.geojson import AirspaceMap, MapError, read_map, read_map_arg

__all__ = ["AirspaceMap", "MapError", "read_map", "read_map_arg"]
