"""Names the ``mission`` command line offers before anything heavier is loaded (the Zenoh
subcommands start without the flight code, numpy or the scenarios)."""

PAPER_SCENARIOS = ("paper-z-step", "paper-z-sine", "paper-roll-step", "paper-roll-sine")
"""The bundled scenarios of the paper's four experiments, in its order."""
PLANT_PROFILES = ("px4", "ideal")
"""``sitl-plant --profile`` values; the first is the default."""
