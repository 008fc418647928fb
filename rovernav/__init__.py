"""rovernav: navigation service for MAVLink ground rovers.

Public, pure core (no I/O, no clocks):

- :mod:`rovernav.maps` -- occupancy grids, map_server loading, inflation, distance fields
- :mod:`rovernav.planning` -- classic and improved A*, polyline optimization, path metrics
"""

__version__ = "0.1.0"
