"""The vehicle's MAVLink services, sans-IO: each answers one protocol."""
