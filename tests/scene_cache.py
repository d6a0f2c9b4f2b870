"""Generated scenes shared by the tests of one session (generation is deterministic)."""

from functools import lru_cache

from rapid_app.scenes import generate_scene


@lru_cache(maxsize=None)
def scene(family: str, seed: int, density=None, trap=None):
    return generate_scene(family, seed, density=density, trap=trap)
