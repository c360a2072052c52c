"""Pick MuJoCo's OpenGL platform before ``mujoco`` is imported (it reads ``MUJOCO_GL`` then).

Without a display, MuJoCo's default (GLFW) cannot create a context, so a headless process that
has not chosen gets EGL (OSMesa is the other headless choice: ``MUJOCO_GL=osmesa``). A choice
made by the user (``MUJOCO_GL`` set) is never overridden.
"""

from __future__ import annotations

import os
import sys

from delta4_env.backends.base import display_available

#: The platform delta4 chose, or None when the user's (or MuJoCo's default) applies.
CHOSEN: str | None = None

if "mujoco" not in sys.modules and not os.environ.get("MUJOCO_GL") and not display_available():
    os.environ["MUJOCO_GL"] = CHOSEN = "egl"


def platform() -> str:
    """The OpenGL platform MuJoCo uses in this process (as ``MUJOCO_GL`` names it)."""
    return os.environ.get("MUJOCO_GL", "") or "glfw (MuJoCo's default)"
