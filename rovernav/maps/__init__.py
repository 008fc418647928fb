"""Occupancy maps: grid type, loaders, inflation and distance fields."""

from rovernav.maps.grid import OccupancyGrid
from rovernav.maps.io import load_map, load_map_server, load_npy, load_text, parse_text_grid

__all__ = ["OccupancyGrid", "load_map", "load_map_server", "load_npy", "load_text",
           "parse_text_grid"]
