"""The navigation service: config, MAVLink and Zenoh adapters, the navigator, systemd notify."""
