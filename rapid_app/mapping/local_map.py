"""Rolling local maps for a fleet (spec 5.4.1, Algorithm 6), one launch per stage.

Per drone a 20 x 20 x 6 m grid at 0.2 m (100 x 100 x 30) centred on the drone. Each
update: (1) when the drone has moved more than a voxel from the map centre, the map rolls
by whole voxels so the drone is central again (shifted-in voxels UNKNOWN; the maps are
ring buffers, so a roll writes only the voxels that enter, see OccupancyMaps.roll); (2) the depth
frame is integrated (free along rays, occupied at returns); (3) the truncated ESDF
([-2, 2] m) is brought up to date by one of three methods (``esdf_method``):

- ``"wavefront"`` (default): the nearest-site wavefront of :mod:`rapid_kernels.wavefront`;
  it follows the rolls (keys hold relative site offsets) and touches only the change
  boxes of the new frame, so a moving drone does not cost a full recompute;
- ``"full"``: the exact transform of every map, batched in one pass;
- ``"windowed"``: the exact windowed update (:class:`IncrementalEsdf`); rolled maps are
  recomputed whole.

(4) the BEV min-projection of eq. 25.

``"auto"`` (the config's default, :func:`resolve_esdf_method`) picks the one measured
fastest for the fleet at hand. UNKNOWN voxels enter the ESDF as free (optimistic, the
default) or occupied (``unknown_occupied``, pessimistic); a pessimistic map also marks the
drone's own voxel and its 26 neighbours free at every update (the drone is flying there; its camera never
sees it, and the drone would otherwise sit inside an obstacle of its own map).
"""

from __future__ import annotations

import numpy as np
import warp as wp

from rapid_kernels.esdf import ExactEsdf
from rapid_kernels.localmap import IncrementalEsdf, bev_min
from rapid_kernels.occupancy import Intrinsics, OccupancyMaps, OccupancyParams
from rapid_kernels.wavefront import WavefrontEsdf

ESDF_METHODS = ("wavefront", "full", "windowed")

# Pessimistic maps: the whole voxels whose centres lie within this distance (m) of the
# drone's voxel along each axis are free (3^3 at 0.2 m; an obstacle that near is a collision).
FREE_RADIUS = 0.4


def resolve_esdf_method(method: str, device: str, batch: int) -> str:
    """``method`` as given, or for ``"auto"`` the update measured fastest for ``batch`` maps
    on ``device`` (docs/benchmarks.md, local-fleet: maps rolling 2 voxels and a 64x64 frame
    each update). CPU (2 cores, 2026-12-21): wavefront 163 / 387 ms against the full
    recompute's 513 / 1933 and the windowed one's 361 / 2889 ms at 4 / 16 maps. CUDA: at
    16 maps the full recompute (1.08 ms) beat the wavefront (1.98 ms, H100, 2026-12-14);
    at 1024, with the exact transform's window passes, full 14.9 ms against the
    wavefront's 18.3 (H200, 2026-12-21; 16.5 / 18.2 on an H100 with the windowed y and x
    passes alone), and with its compact passes 10.8-11.0 against 17.5 (H200, 2026-12-21,
    nineteenth session); 7.6 ms with the store cast and the packed pairs (twentieth)."""
    if method != "auto":
        return method
    if str(device).startswith("cuda"):
        return "full"
    return "wavefront"


class LocalMapFleet:
    """B rolling local maps on one device.

    shape voxels, resolution m, truncation m. ``origins`` (B, 3) numpy: world position of
    each map's lower corner, always a multiple of ``resolution`` from ``anchor``.
    """

    def __init__(self, batch: int, *, shape=(100, 100, 30), resolution: float = 0.2, truncation: float = 2.0,
                 device: str = "cpu", unknown_occupied: bool = False, esdf_method: str = "wavefront",
                 params: OccupancyParams | None = None, exact: dict | None = None):
        self.batch = int(batch)
        self.shape = tuple(int(s) for s in shape)
        self.res = float(resolution)
        self.trunc = float(truncation)
        self.device = device
        self.unknown_occupied = bool(unknown_occupied)
        self.occ = OccupancyMaps(self.shape, self.res, batch=self.batch, device=device, params=params)
        esdf_method = resolve_esdf_method(esdf_method, device, self.batch)
        if esdf_method not in ESDF_METHODS:
            raise ValueError(f"LocalMapFleet: esdf_method {esdf_method!r} is not one of auto, {', '.join(ESDF_METHODS)}")
        self.esdf_method = esdf_method
        if esdf_method == "wavefront":
            self._inc = WavefrontEsdf(self.shape, self.res, self.trunc, batch=self.batch, device=device,
                                      unknown_occupied=self.unknown_occupied)
        elif esdf_method == "windowed":
            self._inc = IncrementalEsdf(self.shape, self.res, self.trunc, batch=self.batch, device=device,
                                        unknown_occupied=self.unknown_occupied)
        else:
            # exact: ExactEsdf's options (its defaults where not given; A/B timing)
            self._full = ExactEsdf(self.shape, self.res, batch=self.batch, device=device, **(exact or {}))
            self._esdf = wp.empty(self.occ.size, dtype=float, device=device)
        self._state = wp.empty(self.occ.size, dtype=wp.uint8, device=device)
        self._bev = wp.empty(self.batch * self.shape[0] * self.shape[1], dtype=float, device=device)
        self.origins = None

    def _centred_origin(self, pos) -> np.ndarray:
        half = 0.5 * np.asarray(self.shape) * self.res
        return np.round((np.asarray(pos, np.float64) - half) / self.res) * self.res

    def reset(self, positions):
        """Empty (UNKNOWN) maps centred on ``positions`` (B, 3) m."""
        self.origins = self._centred_origin(np.asarray(positions).reshape(self.batch, 3))
        self.occ.set_origins(self.origins)
        self.occ.logodds.zero_()
        self.occ.observed.zero_()

    def update(self, positions, depth, cam_pos, cam_quat, intr: Intrinsics):
        """Roll, integrate one depth frame per drone, and refresh ESDF and BEV.

        positions (B, 3) m drone positions; depth (B, H, W) m; cam_pos (B, 3) m;
        cam_quat (B, 4) xyzw (optical frame in the world). Returns the shifts (B, 3) int.
        """
        pos = np.asarray(positions, np.float64).reshape(self.batch, 3)
        if self.origins is None:
            self.reset(pos)
        want = self._centred_origin(pos)
        shift = np.round((want - self.origins) / self.res).astype(np.int32)
        # Algorithm 6: roll only when the drone is more than a voxel off centre (the
        # rounded offset alone would roll at half a voxel).
        off = np.abs(pos - (self.origins + 0.5 * np.asarray(self.shape) * self.res)).max(axis=1)
        shift[off <= self.res] = 0
        if shift.any():
            # A ring-buffer roll: only the voxels that enter are written (see OccupancyMaps.roll).
            self.occ.roll(shift)
            self.origins = self.origins + shift * self.res
            self.occ.set_origins(self.origins)
        if self.unknown_occupied:
            self.occ.mark_free(pos, FREE_RADIUS)
        self.occ.integrate(depth, cam_pos, cam_quat, intr, state_out=self._state)
        if self.esdf_method == "wavefront":
            self._inc.update(self._state, shifts=shift)
        elif self.esdf_method == "windowed":
            # A roll moves every voxel of that map: recompute those maps whole, window the rest.
            self._inc.update(self._state, full=shift.any(axis=1))
        else:
            self._full.compute(self._state, unknown_occupied=self.unknown_occupied, truncation=self.trunc,
                               far=self.trunc, out=self._esdf)
        bev_min(self.esdf, self.shape, self.batch, device=self.device, out=self._bev)
        return shift

    @property
    def esdf(self):
        """(B*nx*ny*nz,) float32 truncated ESDF, metres."""
        return self._esdf if self.esdf_method == "full" else self._inc.esdf

    @property
    def state(self):
        return self._state

    @property
    def bev(self):
        """(B, nx, ny) float32 min over z of the ESDF (eq. 25)."""
        return self._bev.reshape((self.batch, self.shape[0], self.shape[1]))
