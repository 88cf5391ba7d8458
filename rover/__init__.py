"""The `rover` command: the shell that users type into (no autopilot logic lives here)."""
