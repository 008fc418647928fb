"""sitl: the built-in stand-in for the autopilot and the world.

``sitl.world`` is the pure world model (rover, scripted obstacles, perception, ground truth),
``sitl.scenario`` the TOML scenario format, ``sitl.random_scenario`` the suite's generator.
It may use rovernav.geometry and rovernav.maps (map loading), never rovernav's planning,
control or tracking: it is the independent referee (a test checks the imports).
"""
