"""What the companion and the plant both speak: the MAVLink codec, endpoints and links, the Zenoh session and publisher, and the telemetry key names and schemas."""
