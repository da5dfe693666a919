"""A conformance suite for any MAVLink autopilot: the protocol questions this project relies on.

Run it against an autopilot whose API link sends to a free local port::

    pytest --pyargs mavtest.conformance --autopilot udpin:127.0.0.1:14540 \
        [--gcs udpin:127.0.0.1:14550] [--allow-motion] [--signing-key FILE] \
        [--conformance-report report.md]

Each test asks one question (heartbeat, streams and rates, SET_MESSAGE_INTERVAL,
REQUEST_MESSAGE, parameters, ACK semantics, signing, arming rules, OFFBOARD or
GUIDED_NOGPS entry and loss) through :class:`sitl_plant.probe.Probe`, the same code
``python -m sitl_plant.probe`` uses, and checks the answer the autopilot's own
family gives: PX4's as recorded (``px4-sih-probe.json``: the probe of PX4-Autopilot
main of mid 2025, SITL with SIH, from the project's recordings, less its three logs),
ArduCopter's as its recordings and documentation show. Tests that arm the vehicle
run only with ``--allow-motion``. Every test names, in its ``conformance`` marker,
the probe path its answer lives at, so a report row can be set beside the probe's
differences tables in docs/protocol.md.
"""
