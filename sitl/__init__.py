"""sitl: the built-in stand-in for the autopilot and the world (arrives with its own issue).

It may use rovernav.geometry and rovernav.maps, never rovernav's planning, control or tracking.
"""
