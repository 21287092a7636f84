"""Ready-made scenes built on :mod:`pembjax.dem` (each compiles only the physics it needs)."""

from pembjax.scenes.pour import pour_scene
from pembjax.study import polydisperse_radii

__all__ = ["pour_scene", "polydisperse_radii"]
