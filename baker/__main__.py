"""python -m lightbake: the command line (lightbake.cli.main)."""

from lightbake.cli.main import run

run()
