"""Terrain grid as a heightfield, following Legged Gym's ``terrain.py`` / Isaac Gym ``terrain_utils``.

Layout
------
The grid holds ``num_rows`` x ``num_cols`` square tiles of ``tile_size`` m (8 m). Row ``i`` is a difficulty
level, ``d = i / num_rows`` (Legged Gym's curriculum convention); column ``j`` has one terrain kind, whose
integer code is ``column_types(kind, num_cols)[j]``: 0 plane, 1 waves, 2 stairs up, 3 stairs down,
4 obstacles. A flat border of ``border_size`` m surrounds the grid.

Heights are stored as integers in units of ``vertical_scale`` (``height_raw[px, py]``, int16, like Legged
Gym's ``height_field_raw``) with one sample every ``horizontal_scale`` m.

World frame
-----------
World x runs along rows (difficulty), world y along columns. World (0, 0) is the outer corner of tile
(0, 0); the border extends to negative coordinates. Sample ``(px, py)`` sits at world
``(px * hs - border, py * hs - border)`` (Isaac Gym places its heightfield at ``(-border, -border)``).
Tile (i, j) covers x in ``[i * tile, (i + 1) * tile)``, y in ``[j * tile, (j + 1) * tile)``; its origin
is the tile centre with z = the highest sample in the central 2 x 2 m.

Per-difficulty parameters (d in [0, 1))
---------------------------------------
- stairs: step width 0.31 m, step height 0.05 + 0.18 d, central platform 3 m; stairs down is the negated
  pyramid (a pit).
- obstacles: 20 rectangles with sides in {1.0, 1.4, 1.8} m on a 0.4 m lattice, heights drawn from
  {-h, -h/2, h/2, h} with h = 0.05 + 0.2 d (in height units; h/2 truncated symmetrically, whereas Legged
  Gym's ``-h // 2`` rounds the negative half down); the central 3 x 3 m is reset to 0.
- waves: Legged Gym's ``wave_terrain``: ``z = A/2 * (cos(2 pi n y / L) + sin(2 pi n x / L))`` over each tile
  (local pixel coordinates, L = tile length, n = ``num_waves``), so z spans about [-A, A]. Legged Gym gives no
  curriculum for it; this module uses ``A = 0.1 + 0.4 d`` m.

Metric lengths are converted to pixels / height units by truncation, as Legged Gym's ``int(x / scale)``,
with a tiny tolerance so that e.g. 0.15 / 0.005 gives 30 rather than 29.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from mapl.errors import ConfigError

PLANE, WAVES, STAIRS_UP, STAIRS_DOWN, OBSTACLES = 0, 1, 2, 3, 4
KINDS = ("plane", "waves", "stairs", "obstacles")

STAIR_WIDTH = 0.31
PLATFORM_SIZE = 3.0
NUM_OBSTACLES = 20
OBSTACLE_MIN_SIZE, OBSTACLE_MAX_SIZE = 1.0, 2.0
ORIGIN_HALF_WIDTH = 1.0  # origin z = max over the central 2 x 2 m

SCAN_X = np.round(np.arange(-8, 9) * 0.1, 10)  # 17 values, -0.8 .. 0.8
SCAN_Y = np.round(np.arange(-5, 6) * 0.1, 10)  # 11 values, -0.5 .. 0.5


def stair_step_height(d: float) -> float:
    """Stair step height (m) at difficulty ``d``."""
    return 0.05 + 0.18 * d


def obstacle_height(d: float) -> float:
    """Largest discrete-obstacle height (m) at difficulty ``d``."""
    return 0.05 + 0.2 * d


def wave_amplitude(d: float) -> float:
    """Wave amplitude ``A`` (m) at difficulty ``d``; the surface spans about [-A, A]."""
    return 0.1 + 0.4 * d


def _units(length: float, scale: float) -> int:
    """``int(length / scale)`` (truncation toward zero) tolerant of floating-point error."""
    q = length / scale
    return int(np.trunc(q + np.copysign(1e-6, q)))


@dataclass
class TerrainConfig:
    """Terrain grid settings (lengths in metres)."""

    kind: str = "plane"
    num_rows: int = 10
    num_cols: int = 10
    tile_size: float = 8.0
    horizontal_scale: float = 0.1
    vertical_scale: float = 0.005
    border_size: float = 25.0
    num_waves: int = 1

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ConfigError(f"unknown terrain kind {self.kind!r}; expected one of {', '.join(KINDS)}")
        if self.num_rows < 1 or self.num_cols < 1:
            raise ConfigError("terrain num_rows and num_cols must be >= 1")
        if self.tile_size <= 0 or self.horizontal_scale <= 0 or self.vertical_scale <= 0 or self.border_size < 0:
            raise ConfigError("terrain sizes and scales must be positive (border_size >= 0)")


def column_types(kind: str, num_cols: int) -> np.ndarray:
    """Terrain code of each column (np.int16): stairs alternate up (2) / down (3); other kinds use one."""
    if kind == "stairs":
        return np.where(np.arange(num_cols) % 2 == 0, STAIRS_UP, STAIRS_DOWN).astype(np.int16)
    codes = {"plane": PLANE, "waves": WAVES, "obstacles": OBSTACLES}
    if kind not in codes:
        raise ConfigError(f"unknown terrain kind {kind!r}; expected one of {', '.join(KINDS)}")
    return np.full(num_cols, codes[kind], dtype=np.int16)


@dataclass(frozen=True)
class HFieldSpec:
    """What an MJCF ``<hfield>`` and its geom need.

    MuJoCo conventions (checked with ``mj_ray`` in the tests): ``size = (rx, ry, top, bottom)``; the field
    spans [-rx, rx] x [-ry, ry] about the geom; ``data`` is ``(nrow, ncol)`` in ``model.hfield_data`` order,
    row ``r`` at y = -ry + r * 2 ry / (nrow - 1) (first row = lowest y), column ``c`` at
    x = -rx + c * 2 rx / (ncol - 1); surface z = geom z + data * top. ``data`` is normalised to [0, 1] and
    ``pos[2]`` is the lowest terrain height. Note: MJCF's inline ``elevation`` attribute lists the rows in the
    opposite order (first row = highest y), so prefer declaring the hfield without data and calling
    ``Terrain.write_hfield_data`` after loading.
    """

    nrow: int
    ncol: int
    size: tuple[float, float, float, float]
    data: np.ndarray
    pos: tuple[float, float, float]

    def asset_xml(self, name: str = "terrain") -> str:
        """``<hfield>`` element without data (MuJoCo fills zeros; write the data after loading)."""
        size = " ".join(f"{v:.9g}" for v in self.size)
        return f'<hfield name="{name}" nrow="{self.nrow}" ncol="{self.ncol}" size="{size}"/>'

    def geom_xml(self, hfield: str = "terrain", name: str = "terrain", extra: str = "") -> str:
        """``<geom type="hfield">`` element at the right position; ``extra`` adds raw attributes."""
        pos = " ".join(f"{v:.9g}" for v in self.pos)
        tail = f" {extra}" if extra else ""
        return f'<geom name="{name}" type="hfield" hfield="{hfield}" pos="{pos}"{tail}/>'


class ScanWorkspace:
    """Reused buffers for the height scan, grown on demand: a step allocates only its (N, P) result."""

    def __init__(self) -> None:
        self.capacity, self.points = 0, 0

    def get(self, n: int, p: int) -> ScanBuffers:
        """Views of ``n`` rows of (x, y, tmp, ix, iy) buffers for ``p`` points."""
        if n > self.capacity or p != self.points:
            self.capacity, self.points = max(n, self.capacity if p == self.points else 0), p
            floats = np.empty((3, self.capacity, p))
            ints = np.empty((2, self.capacity, p), dtype=np.intp)
            self._buffers = (floats, ints)
        floats, ints = self._buffers
        return ScanBuffers(floats[0, :n], floats[1, :n], floats[2, :n], ints[0, :n], ints[1, :n])


@dataclass(frozen=True)
class ScanBuffers:
    """One query's scratch arrays, each (N, P)."""

    x: np.ndarray
    y: np.ndarray
    tmp: np.ndarray
    ix: np.ndarray
    iy: np.ndarray


class Terrain:
    """A seeded terrain grid: heights, env origins, height queries and the MuJoCo heightfield."""

    def __init__(self, cfg: TerrainConfig, seed: int | np.random.Generator = 0) -> None:
        self.cfg = cfg
        rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        hs, vs = cfg.horizontal_scale, cfg.vertical_scale
        self.tile_px = _units(cfg.tile_size, hs)
        self.border_px = _units(cfg.border_size, hs)
        self.column_codes = column_types(cfg.kind, cfg.num_cols)
        shape = (
            cfg.num_rows * self.tile_px + 2 * self.border_px,
            cfg.num_cols * self.tile_px + 2 * self.border_px,
        )
        self.height_raw = np.zeros(shape, dtype=np.int16)
        self.origins = np.zeros((cfg.num_rows, cfg.num_cols, 3))

        lo = _units(cfg.tile_size / 2 - ORIGIN_HALF_WIDTH, hs)
        hi = _units(cfg.tile_size / 2 + ORIGIN_HALF_WIDTH, hs)
        for j in range(cfg.num_cols):
            for i in range(cfg.num_rows):
                tile = self._make_tile(int(self.column_codes[j]), i / cfg.num_rows, rng)
                x0, y0 = self.border_px + i * self.tile_px, self.border_px + j * self.tile_px
                self.height_raw[x0 : x0 + self.tile_px, y0 : y0 + self.tile_px] = tile
                z = float(tile[lo:hi, lo:hi].max()) * vs
                self.origins[i, j] = ((i + 0.5) * cfg.tile_size, (j + 0.5) * cfg.tile_size, z)

        self._heights = self.height_raw.astype(np.float32) * np.float32(vs)  # metres
        self._min3: np.ndarray | None = None  # flat min-of-three-neighbours field, built on first query
        self._min3_on: dict[torch.device, torch.Tensor] = {}  # its copy on each torch device queried
        self._scan = ScanWorkspace()

    # ----------------------------------------------------------------------------------------- tiles
    def _make_tile(self, code: int, d: float, rng: np.random.Generator) -> np.ndarray:
        n, hs, vs = self.tile_px, self.cfg.horizontal_scale, self.cfg.vertical_scale
        tile = np.zeros((n, n), dtype=np.int16)
        if code in (STAIRS_UP, STAIRS_DOWN):
            step_w, platform = _units(STAIR_WIDTH, hs), _units(PLATFORM_SIZE, hs)
            step_h = _units(stair_step_height(d), vs) * (1 if code == STAIRS_UP else -1)
            start, stop, height = 0, n, 0
            while stop - start > platform:
                start, stop, height = start + step_w, stop - step_w, height + step_h
                tile[start:stop, start:stop] = height
        elif code == OBSTACLES:
            h = _units(obstacle_height(d), vs)
            heights = np.array([-h, -(h // 2), h // 2, h])
            sizes = np.arange(_units(OBSTACLE_MIN_SIZE, hs), _units(OBSTACLE_MAX_SIZE, hs), 4)
            for _ in range(NUM_OBSTACLES):
                w, l = rng.choice(sizes), rng.choice(sizes)
                sx, sy = rng.choice(np.arange(0, n - w, 4)), rng.choice(np.arange(0, n - l, 4))
                tile[sx : sx + w, sy : sy + l] = rng.choice(heights)
            p = _units(PLATFORM_SIZE, hs)
            tile[(n - p) // 2 : (n + p) // 2, (n - p) // 2 : (n + p) // 2] = 0
        elif code == WAVES and self.cfg.num_waves > 0:
            amp = round(0.5 * wave_amplitude(d) / vs)
            div = n / (self.cfg.num_waves * 2 * np.pi)
            px = np.arange(n)
            z = amp * np.cos(px[None, :] / div) + amp * np.sin(px[:, None] / div)
            tile[:] = np.round(z)
        return tile

    # ------------------------------------------------------------------------------ height queries
    def height_at(self, xy: np.ndarray) -> np.ndarray:
        """Terrain height (m) under world points ``xy`` (..., 2) -> (...), as Legged Gym's height scan.

        Points map to sample ``floor((p + border) / hs)``, clipped to the field (so outside points take the
        edge); the result is the minimum of samples (px, py), (px + 1, py) and (px, py + 1).
        """
        if isinstance(xy, torch.Tensor):
            return self._heights_xy_torch(xy[..., 0], xy[..., 1])
        xy = np.asarray(xy)
        return self._heights_xy(xy[..., 0], xy[..., 1])

    @property
    def heights(self) -> np.ndarray:
        """Heights (m) per sample, ``(nx, ny)`` float32. Handing the array out may mean it is about to be
        written (tests edit it), so this drops the cached neighbour minimum; it is rebuilt on the next query."""
        self._min3, self._min3_on = None, {}
        return self._heights

    def _min3_flat(self) -> np.ndarray:
        """``min(h[px, py], h[px + 1, py], h[px, py + 1])`` at every sample, flattened (one gather per query
        instead of three; the last row and column keep their own height and are never indexed)."""
        if self._min3 is None:
            h = self._heights
            m = h.copy()
            m[:-1, :-1] = np.minimum(np.minimum(h[:-1, :-1], h[1:, :-1]), h[:-1, 1:])
            self._min3 = m.ravel()
        return self._min3

    def _heights_xy(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        inv, b = 1.0 / self.cfg.horizontal_scale, self.cfg.border_size
        nx, ny = self._heights.shape
        px = np.clip(np.floor((x + b) * inv), 0, nx - 2).astype(np.intp)
        py = np.clip(np.floor((y + b) * inv), 0, ny - 2).astype(np.intp)
        return np.take(self._min3_flat(), px * ny + py)

    def _heights_xy_torch(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """``_heights_xy`` on torch tensors, on their device (the Warp backend): the same operations."""
        inv, b = 1.0 / self.cfg.horizontal_scale, self.cfg.border_size
        nx, ny = self._heights.shape
        px = torch.clip(torch.floor((x + b) * inv), 0, nx - 2).long()
        py = torch.clip(torch.floor((y + b) * inv), 0, ny - 2).long()
        field = self._min3_on.get(x.device)
        if field is None:
            field = self._min3_on[x.device] = torch.from_numpy(self._min3_flat()).to(x.device)
        return field[px * ny + py]

    def sample_heights(self, base_xy: np.ndarray, base_yaw: np.ndarray, points: np.ndarray) -> np.ndarray:
        """Heights (N, P) at base-frame ``points`` (P, 2) turned by ``base_yaw`` (N,) about ``base_xy`` (N,2).

        Equivalent to Legged Gym's ``quat_apply_yaw(base_quat, points) + base_pos`` followed by ``height_at``,
        with the same floating-point operations in the same order (so the same cells), in reused buffers.
        Torch tensors are sampled on their device by the same operations.
        """
        if isinstance(base_xy, torch.Tensor):
            c, s = torch.cos(base_yaw)[:, None], torch.sin(base_yaw)[:, None]
            pts = torch.as_tensor(points, dtype=torch.float64, device=base_xy.device)  # the env's are there already
            px, py = pts[None, :, 0], pts[None, :, 1]
            return self._heights_xy_torch(c * px - s * py + base_xy[:, 0:1], s * px + c * py + base_xy[:, 1:2])
        w = self._scan.get(len(base_yaw), len(points))
        c, s = np.cos(base_yaw)[:, None], np.sin(base_yaw)[:, None]
        px, py = points[None, :, 0], points[None, :, 1]
        np.subtract(np.multiply(c, px, out=w.x), np.multiply(s, py, out=w.tmp), out=w.x)
        np.add(w.x, base_xy[:, 0:1], out=w.x)
        np.add(np.multiply(s, px, out=w.y), np.multiply(c, py, out=w.tmp), out=w.y)
        np.add(w.y, base_xy[:, 1:2], out=w.y)
        nx, ny = self._heights.shape
        self._cell(w.x, nx, w.ix)
        self._cell(w.y, ny, w.iy)
        np.multiply(w.ix, ny, out=w.ix)
        np.add(w.ix, w.iy, out=w.ix)
        return np.take(self._min3_flat(), w.ix)

    def _cell(self, coord: np.ndarray, size: int, out: np.ndarray) -> None:
        """``clip(floor((coord + border) / hs), 0, size - 2)`` into ``out`` (int); ``coord`` is overwritten."""
        np.add(coord, self.cfg.border_size, out=coord)
        np.multiply(coord, 1.0 / self.cfg.horizontal_scale, out=coord)
        np.floor(coord, out=coord)
        np.clip(coord, 0, size - 2, out=coord)
        out[...] = coord

    def env_origins(self, levels: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """World origins (N, 3) of the tiles (``levels``, ``cols``)."""
        return self.origins[levels, cols]

    # ------------------------------------------------------------------------------------- MuJoCo
    def hfield_spec(self, base_thickness: float = 1.0) -> HFieldSpec:
        """The MuJoCo heightfield matching ``height_raw`` sample for sample (see ``HFieldSpec``)."""
        hs, vs, b = self.cfg.horizontal_scale, self.cfg.vertical_scale, self.cfg.border_size
        nx, ny = self.height_raw.shape
        lo, hi = int(self.height_raw.min()), int(self.height_raw.max())
        span = hi - lo
        data = (self.height_raw.T.astype(np.float64) - lo) / (span if span else 1)
        rx, ry = (nx - 1) * hs / 2, (ny - 1) * hs / 2
        top = span * vs if span else vs  # MuJoCo needs top > 0; all-zero data keeps the surface flat
        return HFieldSpec(
            nrow=ny,
            ncol=nx,
            size=(rx, ry, top, base_thickness),
            data=np.ascontiguousarray(data, dtype=np.float32),
            pos=(rx - b, ry - b, lo * vs),
        )

    def write_hfield_data(self, model, hfield_id: int, spec: HFieldSpec | None = None) -> None:
        """Fill ``model.hfield_data`` for ``hfield_id`` (declared with ``spec``'s nrow, ncol and size).

        After changing the data of a rendered model, upload it with ``mujoco.mjr_uploadHField``.
        """
        spec = spec or self.hfield_spec()
        nrow, ncol = int(model.hfield_nrow[hfield_id]), int(model.hfield_ncol[hfield_id])
        if (nrow, ncol) != (spec.nrow, spec.ncol) or not np.allclose(model.hfield_size[hfield_id], spec.size):
            raise ValueError(
                f"hfield {hfield_id} is {nrow}x{ncol} size {model.hfield_size[hfield_id]}, "
                f"terrain needs {spec.nrow}x{spec.ncol} size {spec.size}"
            )
        adr = int(model.hfield_adr[hfield_id])
        model.hfield_data[adr : adr + nrow * ncol] = spec.data.ravel()


def scan_points() -> np.ndarray:
    """The 187 base-frame height-scan points (187, 2): ``meshgrid(x, y, indexing="ij")`` flattened, so x
    (17 values, -0.8..0.8) is the outer loop and y (11 values, -0.5..0.5) the inner: point k has
    x = SCAN_X[k // 11], y = SCAN_Y[k % 11]."""
    gx, gy = np.meshgrid(SCAN_X, SCAN_Y, indexing="ij")
    return np.stack([gx.ravel(), gy.ravel()], axis=1)


# -------------------------------------------------------------------------------------- curriculum
def assign_tiles(
    num_envs: int, num_cols: int, rng: np.random.Generator, max_init_level: int = 5, num_rows: int = 10
) -> tuple[np.ndarray, np.ndarray]:
    """Initial (levels, cols) per env: levels uniform in 0..min(max_init_level, num_rows - 1), columns
    ``floor(i / (num_envs / num_cols))`` (even blocks, as Legged Gym)."""
    top = min(max_init_level, num_rows - 1)
    levels = rng.integers(0, top + 1, size=num_envs)
    cols = np.floor(np.arange(num_envs) / (num_envs / num_cols)).astype(np.int64)
    return levels, np.minimum(cols, num_cols - 1)


def update_levels(
    levels: np.ndarray,
    distance_walked: np.ndarray,
    command_xy_norm: np.ndarray,
    episode_length_s: float,
    num_rows: int,
    rng: np.random.Generator,
    tile_size: float = 8.0,
) -> np.ndarray:
    """Legged Gym's ``update_terrain_level`` for the envs being reset; returns new levels.

    Up one level if ``distance_walked > tile_size / 2``; otherwise down one if
    ``distance_walked < command_xy_norm * episode_length_s * 0.5`` (Legged Gym passes the maximum episode
    length). Levels are clipped at 0; those reaching ``num_rows`` are redrawn uniformly in [0, num_rows).
    """
    levels = np.asarray(levels)
    up = distance_walked > tile_size / 2
    down = (distance_walked < command_xy_norm * episode_length_s * 0.5) & ~up
    new = levels + up.astype(levels.dtype) - down.astype(levels.dtype)
    redraw = rng.integers(0, num_rows, size=new.shape).astype(levels.dtype)
    return np.where(new >= num_rows, redraw, np.maximum(new, 0))
