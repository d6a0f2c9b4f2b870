"""Procedural worlds: ten scene families from (family, seed) (spec 3.2, 3.4, 4.2.1, 7.3)."""

from .generate import Scene, generate_scene, map_size

__all__ = ["Scene", "generate_scene", "map_size"]
