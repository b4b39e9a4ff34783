"""`python -m app` runs the graspmap CLI."""

import sys

try:
    from app.cli import main
except KeyboardInterrupt:  # Ctrl-C before the CLI could take over: no traceback
    sys.exit(130)

sys.exit(main())
