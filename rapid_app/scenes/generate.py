"""Scene generation from (family, seed) (spec Algorithm 3, section 3.4).

A scene is fully defined by its family and seed (plus the generator version and the
config's scene parameters, which the hash covers): all randomness comes from one
``numpy.random.Generator`` seeded by ``SeedSequence([family index, seed])``.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass, field

import numpy as np

from ..config import DIFFICULTY, FAMILIES, ConfigError, ScenesConfig
from .appearance import sample_appearance, sample_materials
from .builder import OBSTACLE, ROLE_NAMES, SceneBuilder
from .families import BUILDERS
from .traps import TRAP_KINDS, apply_trap, has_trap

GENERATOR_VERSION = 1


@dataclass
class Scene:
    """One procedural map. World frame ENU, metres; x, y in [-L/2, L/2], z in [0, H].

    Primitives (P,): prim_kind (see rapid_kernels.types), prim_pos (P, 3),
    prim_quat (P, 4) xyzw, prim_params (P, 4), prim_obj (P,) object id.
    Objects (O,): categories, roles (0 obstacle, 1 floor, 2 ceiling, 3 wall),
    poisson (placed by Poisson-disk sampling), parts (list of (K, 6) bounds) and
    materials (albedo (O,), tint (O, 3), roughness (O,), metallic (O,), texture_seed (O,)).
    """

    family: str
    seed: int
    difficulty: str
    size: tuple
    prim_kind: np.ndarray
    prim_pos: np.ndarray
    prim_quat: np.ndarray
    prim_params: np.ndarray
    prim_obj: np.ndarray
    categories: list
    roles: np.ndarray
    poisson: np.ndarray
    parts: list
    materials: dict
    appearance: dict
    trap: dict | None
    params: dict
    ceiling_z: float
    enclosed: bool
    scene_hash: str = ""
    _cache: dict = field(default_factory=dict, repr=False)

    def __getstate__(self):
        # The cache holds device objects of this process (Warp arrays, BVHs): a pickled
        # scene (a planning worker's result) rebuilds them where it is used.
        state = dict(self.__dict__)
        state["_cache"] = {}
        return state

    @property
    def L(self) -> float:
        return float(self.size[0])

    @property
    def H(self) -> float:
        return float(self.size[2])

    @property
    def num_obstacles(self) -> int:
        return int((self.roles == OBSTACLE).sum())

    @property
    def open_area(self) -> float:
        """Map floor area (m^2) outside a trap barrier and its free strips."""
        return float(self.params.get("open_area_m2", self.L * self.L))

    @property
    def density(self) -> float:
        """Counted obstacles per 100 m^2 of open map floor (Table 3's unit)."""
        return self.num_obstacles / (self.open_area / 100.0)

    def primitives(self, device: str = "cpu"):
        """Device-resident :class:`rapid_kernels.geometry.PrimitiveSet` (cached per device)."""
        key = ("prims", device)
        if key not in self._cache:
            from rapid_kernels.geometry import PrimitiveSet
            self._cache[key] = PrimitiveSet(self.prim_kind, self.prim_pos, self.prim_quat, self.prim_params,
                                            self.prim_obj, device=device)
        return self._cache[key]

    def bounds(self):
        return np.array([-0.5 * self.L, -0.5 * self.L, 0.0]), np.array([0.5 * self.L, 0.5 * self.L, self.H])

    @property
    def scene_id(self) -> str:
        """family_seed, with the overrides appended when density or trap were forced."""
        sid = f"{self.family}_{self.seed:06d}"
        forced = self.params.get("forced", {})
        if forced.get("density") is not None:
            sid += f"_d{forced['density']:g}"
        if forced.get("trap") is not None:
            sid += f"_trap-{forced['trap']}"
        return sid

    def registry_entry(self) -> dict:
        """The scene registry record (spec 8.2.1): enough to replay the map exactly with
        ``generate_scene(family, seed, density=forced.density, trap=forced.trap)`` under
        the recorded scene parameters and numpy version."""
        return {
            "scene_id": self.scene_id,
            "numpy_version": np.__version__,
            "family": self.family,
            "seed": int(self.seed),
            "scene_hash": self.scene_hash,
            "difficulty": self.difficulty,
            "generator_version": GENERATOR_VERSION,
            "size_m": list(map(float, self.size)),
            "density_target": self.params["density_target"],
            "density": round(self.density, 4),
            "num_obstacles": self.num_obstacles,
            "num_objects": len(self.categories),
            "num_primitives": int(self.prim_kind.shape[0]),
            "trap": self.trap,
            "appearance": self.appearance,
            "params": self.params,
        }


def scene_rng(family: str, seed: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([FAMILIES.index(family), int(seed), GENERATOR_VERSION]))


def _hash(family, seed, cfg_params: dict, kind, pos, quat, params, obj, materials, appearance, trap) -> str:
    h = hashlib.sha256()
    h.update(json.dumps({"family": family, "seed": int(seed), "version": GENERATOR_VERSION,
                         "params": cfg_params, "appearance": appearance, "trap": trap},
                        sort_keys=True, default=float).encode())
    # Rounded to 1 um / 1e-6 so that last-ulp differences of libm between machines do
    # not change the hash.
    for a in (kind, obj, materials["texture_seed"]):
        h.update(np.ascontiguousarray(a, dtype="<i8").tobytes())
    for a in (pos, quat, params, materials["albedo"], materials["roughness"], materials["metallic"]):
        h.update(np.ascontiguousarray(np.round(np.asarray(a, dtype=np.float64), 6) + 0.0, dtype="<f8").tobytes())
    return h.hexdigest()[:16]


def map_size(family: str, cfg: ScenesConfig):
    s = cfg.size_hard if DIFFICULTY[family] == "hard" else cfg.size_easy_medium
    return float(s[0]), float(s[1]), float(s[2])


def generate_scene(family: str, seed: int, cfg: ScenesConfig | None = None, *, density: float | None = None,
                   trap: str | None = None) -> Scene:
    """Generate the scene (family, seed).

    density: override of the obstacle density (obstacles per 100 m^2); default draws
    U(Table 3 range). trap: force a trap kind ("corridor", "cul_de_sac", "s_curve") or
    "none"; default follows ``cfg.trap_share`` by seed.
    """
    cfg = cfg or ScenesConfig()
    if family not in FAMILIES:
        raise ConfigError(f"unknown scene family {family!r}; families: {', '.join(FAMILIES)}")
    if int(seed) < 0:
        raise ConfigError(f"seed: {seed!r} must be >= 0")
    if density is not None and not (isinstance(density, (int, float)) and 0.0 <= density <= 200.0
                                    and math.isfinite(density)):
        raise ConfigError(f"density: {density!r} is not allowed; obstacles per 100 m^2 must be in [0, 200]")
    fp = cfg.families[family]
    rng = scene_rng(family, seed)
    L, _, H = map_size(family, cfg)
    b = SceneBuilder(rng, L, H, cfg.clearance, cfg.scale, cfg.tree_tilt_max_deg)
    rho = float(rng.uniform(*fp.density))  # drawn even when overridden: same stream after
    if density is not None:
        rho = float(density)
    target = int(round(rho * L * L / 100.0))
    b.rho = rho
    b.glass_share = cfg.glass_building_share
    b.rho_bounds = tuple(fp.density) if density is None else None
    if trap is None:
        trap_kind = TRAP_KINDS[int(rng.integers(len(TRAP_KINDS)))] if has_trap(int(seed), cfg.trap_share) else None
    elif trap == "none":
        trap_kind = None
    elif trap in TRAP_KINDS:
        trap_kind = trap
    else:
        raise ConfigError(f"trap: {trap!r} is not allowed; choose one of none, {', '.join(TRAP_KINDS)}")
    trap_info = {}
    if trap_kind is not None:
        def hook():
            trap_info.update(apply_trap(b, trap_kind))
        b.trap_hook = hook
    b.floor()
    BUILDERS[family](b, target)
    kind, pos, quat, params, obj = b.arrays()
    cats = [o["category"] for o in b.objects]
    mat_rng = np.random.default_rng(np.random.SeedSequence([FAMILIES.index(family), int(seed), GENERATOR_VERSION, 1]))
    materials = sample_materials(cats, [o["metal"] for o in b.objects], cfg, mat_rng)
    appearance = sample_appearance(fp, cfg, mat_rng)
    scene_params = {
        "density_target": round(rho, 6),
        "target_obstacles": b.fill_target(target),
        "open_area_m2": round(L * L * b.open_fraction(), 6),
        "clearance": cfg.clearance,
        "scale": list(cfg.scale),
        "tree_tilt_max_deg": cfg.tree_tilt_max_deg,
        "trap_share": cfg.trap_share,
        "family_params": {"density": list(fp.density), "illuminance_lux": list(fp.illuminance_lux),
                          "fog": list(fp.fog), "rain_max": fp.rain_max, "times_of_day": list(fp.times_of_day)},
        "size": [L, L, H],
        "materials": {"albedo": list(cfg.albedo), "roughness": list(cfg.roughness), "metallic": list(cfg.metallic),
                      "metallic_metal": list(cfg.metallic_metal), "bare_metal_share": cfg.bare_metal_share,
                      "glass_building_share": cfg.glass_building_share},
        "lighting": {"sun_angular_diameter_deg": list(cfg.sun_angular_diameter_deg),
                     "dynamic_light_share": cfg.dynamic_light_share},
        "forced": {"density": density, "trap": trap},
    }
    trap_rec = _jsonable(trap_info) if trap_kind is not None else None
    scene = Scene(
        family=family, seed=int(seed), difficulty=DIFFICULTY[family], size=(L, L, H),
        prim_kind=kind, prim_pos=pos, prim_quat=quat, prim_params=params, prim_obj=obj,
        categories=cats, roles=np.array([o["role"] for o in b.objects], np.int32),
        poisson=np.array([o["poisson"] for o in b.objects], bool), parts=[o["parts"] for o in b.objects],
        materials=materials, appearance=appearance, trap=trap_rec, params=scene_params,
        ceiling_z=float(b.ceiling_z), enclosed=bool(b.enclosed),
    )
    scene.scene_hash = _hash(family, seed, scene_params, kind, pos, quat, params, obj, materials, appearance,
                             trap_rec)
    return scene


def _jsonable(x):
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return round(float(x), 6)
    if isinstance(x, (np.integer,)):
        return int(x)
    return x


__all__ = ["Scene", "generate_scene", "scene_rng", "ROLE_NAMES", "map_size"]
