"""What the study commands (robustness, tune, calibrate) share: running one and ``--json``."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable
from typing import Any


def run_study(
    run: Callable[..., dict[str, Any]], config: Any, args: argparse.Namespace
) -> dict[str, Any] | None:
    """``run(config, --out, address, workers, resume, progress)``; with ``--json`` its document
    is printed on stdout (one line) and None returned, else the document for the caller's
    summary."""
    doc = run(
        config,
        args.out,
        address=args.address,
        workers=args.workers,
        resume=args.resume,
        progress=not args.quiet,
    )
    if args.json:
        json.dump(doc, sys.stdout)
        sys.stdout.write("\n")
        return None
    return doc
