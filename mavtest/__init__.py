"""Protocol-level test kit: a pytest plugin for sitl-plant and a conformance suite for any MAVLink autopilot."""
