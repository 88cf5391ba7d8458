"""Ground-station clients of the vehicle's protocols, sans-IO (used by `rover` commands)."""
