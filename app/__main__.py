"""`python -m app` runs the graspmap CLI."""

import sys

from app.cli import main

sys.exit(main())
