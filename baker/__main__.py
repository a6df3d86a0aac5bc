"""python -m lightbake: the command line (lightbake.cli.main)."""

import sys

from lightbake.cli.main import main

sys.exit(main())
