"""`graspmap evaluate`: run the virtual Liberty's known objects through each sensor model and print how
the maps and the measured sizes compare with the true surfaces (a Markdown table, or JSON).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from app.config import ConfigError, load_config
from app.evaluate import (
    aggregate,
    default_cases,
    format_sweep,
    format_table,
    run_cases,
    sweep_cases,
    sweep_summary,
)
from app.progress import StderrProgress
from devices.virtual.objects import OBJECTS
from mapping.sensor_models import MODEL_NAMES


def _names(text: str | None, known: tuple[str, ...], what: str) -> list[str]:
    if text is None:
        return list(known)
    names = [t.strip().lower() for t in text.split(",") if t.strip()]
    bad = [n for n in names if n not in known]
    if not names or bad:
        raise ConfigError(f"--{what} is {text!r}, expected a comma-separated list of {', '.join(known)}")
    return names


def add_parser(subparsers: Any) -> None:
    """Register `graspmap evaluate`."""
    p = subparsers.add_parser(
        "evaluate",
        help="score the sensor models on the virtual Liberty's known objects",
        description="Explore the known objects with the simulated hand (15 Hz, three fingers, reach "
        "included), map them with each sensor model, measure their size and shape, and "
        "print Chamfer distance, F-scores, precision, coverage, centroid and size errors "
        "against the true surfaces.",
    )
    p.add_argument("--objects", metavar="A,B", help=f"objects (default all: {','.join(OBJECTS)})")
    p.add_argument("--models", metavar="A,B", help=f"sensor models (default all: {','.join(MODEL_NAMES)})")
    p.add_argument(
        "--seconds",
        type=float,
        default=90.0,
        metavar="S",
        help="exploration time per object (default 90, as the seed)",
    )
    p.add_argument(
        "--seeds",
        type=int,
        default=1,
        metavar="N",
        help="explorations per object and model, seeds 0..N-1 (default 1)",
    )
    p.add_argument(
        "--noise-cm", type=float, default=0.2, metavar="CM", help="tracker noise per axis (default 0.2)"
    )
    p.add_argument(
        "--cell-cm", type=float, default=None, metavar="CM", help="cell size (default: config, 0.5)"
    )
    p.add_argument(
        "--config",
        metavar="F.toml",
        type=Path,
        help="experiment config (origin, side, sigma, threshold, p_hit)",
    )
    p.add_argument(
        "--sweep",
        action="store_true",
        help="also sweep exploration time (15-180 s), noise (0.1-0.5 cm), cell (0.25-1 cm)",
    )
    p.add_argument("--json", action="store_true", help="print JSON instead of tables")
    p.add_argument("--no-progress", action="store_true", help="no progress on stderr")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """Run the evaluation and print the tables (or JSON) on stdout."""
    objects = _names(args.objects, OBJECTS, "objects")
    models = _names(args.models, MODEL_NAMES, "models")
    if not args.seconds > 0:
        raise ConfigError(f"--seconds is {args.seconds}, expected > 0")
    if args.seeds < 1:
        raise ConfigError(f"--seeds is {args.seeds}, expected at least 1")
    if not args.noise_cm >= 0:
        raise ConfigError(f"--noise-cm is {args.noise_cm}, expected >= 0")
    cfg = load_config(args.config, {"cell_cm": args.cell_cm})
    progress = StderrProgress(sys.stderr, "graspmap evaluate", enabled=not args.no_progress)
    cases = default_cases(objects, models, args.seconds, args.seeds, args.noise_cm, cfg.cell_cm)
    sweeps = sweep_cases(objects, models, args.seeds) if args.sweep else {}
    total = len(cases) + sum(len(c) for c in sweeps.values())
    done = 0

    def step(label: str, _fraction: float) -> None:
        nonlocal done
        done += 1
        progress(label, done / total)

    results = run_cases(cases, cfg, step)
    rows = aggregate(results)
    sweep_out: dict[str, list[dict[str, object]]] = {}
    for factor, fcases in sweeps.items():
        sweep_out[factor] = sweep_summary(run_cases(fcases, cfg, step), factor)
    progress.done()

    if args.json:
        doc: dict[str, object] = {
            "settings": {
                "objects": objects,
                "models": models,
                "seconds": args.seconds,
                "seeds": args.seeds,
                "noise_cm": args.noise_cm,
                "cell_cm": cfg.cell_cm,
                "rate_hz": 15.0,
                "origin_cm": list(cfg.origin_cm),
            },
            "rows": [r.to_dict() for r in rows],
        }
        if sweep_out:
            doc["sweep"] = sweep_out
        print(json.dumps(doc, indent=2, allow_nan=True))
        return 0
    print(
        f"{len(objects)} objects x {len(models)} models x {args.seeds} seed(s), {args.seconds:g} s "
        f"at 15 Hz, noise {args.noise_cm:g} cm, cells {cfg.cell_cm:g} cm; extent errors are "
        "measured - true, mean over seeds"
    )
    print()
    print(format_table(rows))
    for factor, summary in sweep_out.items():
        print()
        print(
            f"sweep over {factor} (others at 90 s, 0.2 cm noise, 0.5 cm cells; means over objects and seeds)"
        )
        print()
        print(format_sweep(summary, factor))
    return 0
