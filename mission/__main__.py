"""python -m mission: the same as the mission command."""

from mission.cli import entry

entry()
