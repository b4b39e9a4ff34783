"""`graspmap calibrate KIND ...`: calibrations whose results go into the experiment config.

Each kind lives in its own module `app.calibrate_<kind>` with `add_parser(subparsers)`, which
registers `calibrate <kind>` and sets its `run`; this module only lists and dispatches them. Keep
those modules light at import time (the work imports what it needs). Writing the result into a
config file is `app.toml_merge.merge_toml_table`, shared by every kind.
"""

from __future__ import annotations

import importlib
from typing import Any

#: Calibration kinds, each a module app.calibrate_<kind>, in the order `--help` lists them.
KINDS: tuple[str, ...] = ("pivot", "workspace")


def add_parser(subparsers: Any) -> None:
    """Register `graspmap calibrate` and every kind under it."""
    p = subparsers.add_parser(
        "calibrate",
        help="calibrate the set-up (pivot: a sensor's tip offset; workspace: the table by touch) and "
        "write it into the config",
        description="Calibrations whose results go into the experiment config (--write-config F.toml "
        "merges them, keeping everything else in the file).",
    )
    sub = p.add_subparsers(dest="kind", metavar="KIND", required=True)
    for kind in KINDS:
        importlib.import_module(f"app.calibrate_{kind}").add_parser(sub)
