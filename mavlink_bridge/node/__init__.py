"""The vehicle node behind the services, the shell around it, its runners and state."""
