"""What the companion and the plant both speak: the MAVLink codec, endpoints and links, the Zenoh
session and publisher, the telemetry key names and schemas, and PX4's attitude and rate defaults."""
