"""`python -m zenform`: the `zenform` command, exiting with its code."""

import sys

from .cli import main

sys.exit(main())
