"""python -m sitl_plant: the same as the sitl-plant command."""

from sitl_plant.cli import entry

entry()
