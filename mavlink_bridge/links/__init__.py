"""Links: UDP, TCP and serial channels of bytes, routing between them, telemetry logs."""
