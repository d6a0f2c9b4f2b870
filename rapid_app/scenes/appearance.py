"""Appearance parameters for the sensor stage (Table 3 lighting/weather, section 10.2.3).

Lighting is drawn per episode (Table 14); the scene carries one draw from its own seed so
that a scene alone can be rendered, and episodes may redraw with their own generator.
"""

from __future__ import annotations

import math

import numpy as np

from ..config import FamilyParams, ScenesConfig

# Where in the family's illuminance range each time of day falls (log-scale fractions):
# noon is the bright end, night the dark end.
_TOD_BAND = {"night": (0.0, 0.25), "dawn": (0.2, 0.55), "dusk": (0.35, 0.7), "noon": (0.7, 1.0)}


def sample_appearance(fp: FamilyParams, cfg: ScenesConfig, rng: np.random.Generator) -> dict:
    """Lighting and weather of one episode: time of day, lux, fog, rain, sun, lights."""
    tod = str(fp.times_of_day[int(rng.integers(len(fp.times_of_day)))])
    lo, hi = fp.illuminance_lux
    a, b = _TOD_BAND[tod]
    if len(fp.times_of_day) == 1:
        a, b = 0.0, 1.0
    llo, lhi = math.log(max(lo, 1e-3)), math.log(max(hi, 1e-3))
    lux = math.exp(llo + (lhi - llo) * rng.uniform(a, b)) if hi > lo else float(lo)
    return {
        "time_of_day": tod,
        "illuminance_lux": float(lux),
        "fog_density": float(rng.uniform(*fp.fog)),
        "rain_intensity": float(rng.uniform(0.0, fp.rain_max)),
        "sun_angular_diameter_deg": float(rng.uniform(*cfg.sun_angular_diameter_deg)),
        "dynamic_lights": bool(rng.random() < cfg.dynamic_light_share),
    }


# Base tint per category (for colour renders and the top-down picture); albedo scales it.
CATEGORY_TINT = {
    "floor": (0.55, 0.52, 0.48), "ceiling": (0.8, 0.8, 0.8), "boundary": (0.6, 0.6, 0.62),
    "wall": (0.85, 0.83, 0.78), "lintel": (0.85, 0.83, 0.78), "trap_wall": (0.9, 0.3, 0.2),
    "desk": (0.6, 0.45, 0.3), "chair": (0.2, 0.25, 0.5), "partition": (0.5, 0.6, 0.7),
    "cabinet": (0.5, 0.5, 0.55), "plant": (0.2, 0.6, 0.25), "ceiling_lamp": (0.95, 0.95, 0.7),
    "shelf": (0.85, 0.5, 0.1), "crate": (0.7, 0.55, 0.3), "forklift": (0.95, 0.75, 0.1),
    "pallet": (0.6, 0.45, 0.25), "barrel": (0.25, 0.35, 0.6),
    "tree": (0.15, 0.55, 0.2), "sapling": (0.35, 0.7, 0.3), "log": (0.45, 0.3, 0.15),
    "bush": (0.25, 0.5, 0.15), "rock": (0.5, 0.5, 0.5),
    "building": (0.7, 0.65, 0.6), "glass_facade": (0.55, 0.75, 0.9), "lamp_post": (0.3, 0.3, 0.3),
    "traffic_sign": (0.9, 0.2, 0.2), "bench": (0.55, 0.35, 0.2), "bin": (0.2, 0.45, 0.2),
    "car": (0.7, 0.1, 0.15), "bus_shelter": (0.5, 0.6, 0.65),
    "rock_wall": (0.45, 0.4, 0.35), "floor_mound": (0.45, 0.4, 0.35), "ceiling_mound": (0.4, 0.35, 0.3),
    "stalactite": (0.6, 0.55, 0.45), "stalagmite": (0.75, 0.65, 0.5), "boulder": (0.5, 0.45, 0.4),
    "column": (0.65, 0.6, 0.55),
    "maze_wall": (0.35, 0.55, 0.8), "post": (0.2, 0.3, 0.5), "hanging_panel": (0.8, 0.4, 0.6),
    "pillar": (0.45, 0.42, 0.38), "rail": (0.6, 0.6, 0.65), "timber_set": (0.6, 0.4, 0.2),
    "duct": (0.7, 0.7, 0.75), "mine_cart": (0.4, 0.3, 0.25), "rock_pile": (0.5, 0.45, 0.4), "cable": (0.1, 0.1, 0.1),
    "scaffold_pole": (0.8, 0.8, 0.85), "scaffold_ledger": (0.8, 0.8, 0.85), "platform": (0.9, 0.6, 0.1),
    "rack_frame": (0.3, 0.4, 0.7), "pipe": (0.75, 0.3, 0.2), "tank": (0.85, 0.85, 0.8), "container": (0.2, 0.5, 0.7),
    "crane": (0.95, 0.8, 0.1), "valve": (0.8, 0.1, 0.1), "chain": (0.3, 0.3, 0.3), "light_pole": (0.3, 0.3, 0.3),
    "broken_wall": (0.7, 0.6, 0.5), "collapsed_floor": (0.6, 0.55, 0.5), "rubble": (0.55, 0.5, 0.45),
    "beam": (0.5, 0.35, 0.25), "slab": (0.65, 0.62, 0.6), "rebar": (0.5, 0.25, 0.15), "falling_debris": (0.6, 0.5, 0.4),
    "giant_tree": (0.1, 0.45, 0.15), "palm": (0.3, 0.65, 0.2), "vine": (0.2, 0.5, 0.1), "liana": (0.3, 0.4, 0.1),
    "foliage": (0.15, 0.65, 0.2), "fern": (0.3, 0.75, 0.3),
}


GLASS = frozenset({"glass_facade"})  # always specular (Table 3's glass reflections)


def sample_materials(categories, metal_flags, cfg: ScenesConfig, rng: np.random.Generator) -> dict:
    """Per-object PBR material (eq. 78): albedo U(0.1, 0.9), roughness U(0.2, 0.9),
    metallic U(0, 0.3), a texture seed, and the category's RGB tint (for colour renders;
    the albedo is its brightness). Specular objects take metallic from
    cfg.metallic_metal: every glass object (category in ``GLASS``) and, of the objects
    flagged metal, a ``cfg.bare_metal_share`` drawn per object (bare steel); the other
    metal objects are painted, and paint is a dielectric (eq. 78). Shapes: albedo,
    roughness, metallic, texture_seed (O,); tint (O, 3).
    """
    n = len(categories)
    albedo = rng.uniform(*cfg.albedo, size=n)
    tint = np.array([CATEGORY_TINT.get(c, (0.6, 0.6, 0.6)) for c in categories], dtype=np.float64).reshape(n, 3)
    rough = rng.uniform(*cfg.roughness, size=n)
    shiny_metal = rng.uniform(*cfg.metallic_metal, size=n)
    dielectric = rng.uniform(*cfg.metallic, size=n)
    tex = rng.integers(0, 2**31 - 1, size=n, dtype=np.int64)
    # Drawn after the other draws, so that albedo, roughness and texture seeds stay
    # those of the same seed before the share existed.
    bare = rng.random(n) < cfg.bare_metal_share
    glass = np.array([c in GLASS for c in categories], bool).reshape(n)
    metal = np.where(glass | (np.asarray(metal_flags, bool).reshape(n) & bare), shiny_metal, dielectric)
    return {"albedo": albedo, "tint": tint, "roughness": rough, "metallic": metal, "texture_seed": tex}
