"""Keep numba's on-disk cache honest across modules.

numba's ``cache=True`` keys a compiled function on its own source file only. A kernel that
inlines a jitted function of another module (:func:`delta4_env.friction.joint_loss`) or reads
another module's constants (the observation layout of :mod:`delta4_env.observation`) would
load stale machine code after that other module changed. :func:`guard` drops a module's cache
files whenever the sources it depends on change, before anything is compiled or loaded.
"""

from __future__ import annotations

import hashlib
from pathlib import Path


def guard(module_file: str, *dependencies: str) -> None:
    """Delete the numba cache of ``module_file`` if the files in ``dependencies`` changed."""
    path = Path(module_file)
    cache = path.parent / "__pycache__"
    digest = hashlib.sha256()
    for dep in dependencies:
        digest.update(Path(dep).read_bytes())
    stamp = cache / f"{path.stem}.delta4-deps"
    try:
        if stamp.read_text() == digest.hexdigest():
            return
    except OSError:
        pass
    try:
        for stale in cache.glob(f"{path.stem}.*.nb[ic]"):
            stale.unlink(missing_ok=True)
        cache.mkdir(exist_ok=True)
        stamp.write_text(digest.hexdigest())
    except OSError:  # a read-only install: numba then caches elsewhere (NUMBA_CACHE_DIR)
        pass
