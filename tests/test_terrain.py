"""Tests for the terrain grid (mapl.sim.terrain)."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from mapl.errors import ConfigError
from mapl.sim.terrain import (
    OBSTACLES,
    STAIRS_DOWN,
    STAIRS_UP,
    WAVES,
    Terrain,
    TerrainConfig,
    assign_tiles,
    column_types,
    obstacle_height,
    scan_points,
    update_levels,
    wave_amplitude,
)

HS, VS, TILE = 0.1, 0.005, 8.0


def make(kind: str, rows: int = 10, cols: int = 2, border: float = 1.0, seed: int = 0) -> Terrain:
    return Terrain(TerrainConfig(kind=kind, num_rows=rows, num_cols=cols, border_size=border), seed=seed)


def tile_raw(t: Terrain, row: int, col: int) -> np.ndarray:
    x0, y0 = t.border_px + row * t.tile_px, t.border_px + col * t.tile_px
    return t.height_raw[x0 : x0 + t.tile_px, y0 : y0 + t.tile_px]


@pytest.fixture(scope="module")
def stairs() -> Terrain:
    return make("stairs")


def test_column_types_and_config():
    assert column_types("stairs", 5).tolist() == [STAIRS_UP, STAIRS_DOWN, STAIRS_UP, STAIRS_DOWN, STAIRS_UP]
    assert column_types("stairs", 5).dtype == np.int16
    assert column_types("plane", 3).tolist() == [0, 0, 0]
    assert column_types("waves", 2).tolist() == [WAVES] * 2
    assert column_types("obstacles", 2).tolist() == [OBSTACLES] * 2
    with pytest.raises(ConfigError):
        TerrainConfig(kind="gaps")


def test_grid_shape_and_default_border():
    t = Terrain(TerrainConfig(kind="plane", num_cols=3))
    assert t.height_raw.shape == (10 * 80 + 500, 3 * 80 + 500)
    assert not t.height_raw.any()
    assert t.origins.shape == (10, 3, 3)
    np.testing.assert_allclose(t.origins[2, 1], [20.0, 12.0, 0.0])


def test_stairs_up_treads_at_half_difficulty(stairs):
    row, step = 5, 0.14  # d = 0.5: 0.05 + 0.18 * 0.5 = 0.14 m = 28 units
    y = np.full(10, 4.05)  # column 0 centre line
    k = np.arange(10)
    x = row * TILE + (3 * k + 1) * HS + 0.05  # middle of tread k (3 px = 0.3 m each)
    h = stairs.height_at(np.stack([x, y], axis=1))
    np.testing.assert_allclose(h, k * step, atol=1e-6)
    # the same treads coming in from the far edge of the tile
    x_far = (row + 1) * TILE - (3 * k + 1) * HS - 0.05
    np.testing.assert_allclose(stairs.height_at(np.stack([x_far, y], axis=1)), k * step, atol=1e-6)


def test_stair_heights_are_quantised(stairs):
    # d = 0.3: 0.104 m -> 20 units (Legged Gym truncates) = 0.10 m per step
    raw = tile_raw(stairs, 3, 0)
    assert raw[4, 40] == 20 and raw[7, 40] == 40 and raw.max() == 9 * 20


def test_stairs_down_is_negated(stairs):
    for row in (0, 4, 9):
        np.testing.assert_array_equal(tile_raw(stairs, row, 1), -tile_raw(stairs, row, 0))
    assert stairs.origins[5, 1, 2] == pytest.approx(-9 * 0.14)


def test_obstacle_heights_and_platform():
    t = make("obstacles", cols=2)
    for row in range(10):
        h = int(obstacle_height(row / 10) / VS + 1e-6)
        for col in range(2):
            raw = tile_raw(t, row, col)
            assert set(np.unique(raw)) <= {0, h, -h, h // 2, -(h // 2)}
            assert (raw != 0).mean() > 0.1
            assert not raw[25:55, 25:55].any()  # central 3 m platform
            assert t.origins[row, col, 2] == 0.0


def test_waves_amplitude_grows_with_difficulty():
    t = make("waves", cols=1)
    spans = np.array([np.ptp(tile_raw(t, row, 0)) * VS for row in range(10)])
    assert np.all(np.diff(spans) > 0)
    for row in range(10):
        assert np.abs(tile_raw(t, row, 0)).max() * VS <= wave_amplitude(row / 10) + VS


@pytest.mark.parametrize("kind", ["stairs", "obstacles", "waves"])
def test_origin_z_is_max_of_central_square(kind):
    t = make(kind, rows=3, cols=2)
    nx, ny = t.heights.shape
    wx = np.arange(nx) * HS - 1.0
    wy = np.arange(ny) * HS - 1.0
    for i in range(3):
        for j in range(2):
            cx, cy, cz = t.origins[i, j]
            assert (cx, cy) == pytest.approx(((i + 0.5) * TILE, (j + 0.5) * TILE))
            mx = (wx > cx - 1 - 1e-6) & (wx < cx + 1 - 1e-6)
            my = (wy > cy - 1 - 1e-6) & (wy < cy + 1 - 1e-6)
            assert mx.sum() == 20 and my.sum() == 20
            assert cz == pytest.approx(t.heights[np.ix_(mx, my)].max())


def test_height_at_takes_min_of_three_neighbours_and_clamps():
    t = make("plane", rows=1, cols=1)
    px, py = 30, 40
    t.heights[px, py], t.heights[px + 1, py], t.heights[px, py + 1] = 0.5, 0.3, 0.4
    t.heights[px + 1, py + 1] = -1.0  # not a neighbour in Legged Gym's rule
    p = np.array([[px * HS - 1.0 + 0.05, py * HS - 1.0 + 0.05]])
    assert t.height_at(p)[0] == pytest.approx(0.3)
    t.heights[0, 0], t.heights[-2, -2] = 0.2, 0.7
    t.heights[1, 0] = t.heights[0, 1] = 0.2
    t.heights[-1, -2] = t.heights[-2, -1] = 0.7
    far = np.array([[-50.0, -50.0], [500.0, 500.0]])
    np.testing.assert_allclose(t.height_at(far), [0.2, 0.7])
    assert t.height_at(np.zeros((4, 3, 2))).shape == (4, 3)


def test_scan_points_order():
    p = scan_points()
    assert p.shape == (187, 2)
    np.testing.assert_allclose(p[0], [-0.8, -0.5])
    np.testing.assert_allclose(p[1], [-0.8, -0.4])
    np.testing.assert_allclose(p[11], [-0.7, -0.5])
    np.testing.assert_allclose(p[-1], [0.8, 0.5])
    np.testing.assert_allclose(p[93], [0.0, 0.0], atol=1e-12)


def test_sample_heights_yaw_rotation():
    t = make("plane", rows=2, cols=2)
    nx, ny = t.heights.shape
    t.heights[:] = (np.arange(nx)[:, None] * 1.0 + np.arange(ny)[None, :] * 0.01).astype(np.float32)
    base = np.array([[5.05, 6.05], [5.05, 6.05], [9.33, 3.71]])
    yaw = np.array([0.0, np.pi / 2, 0.7])
    pts = np.array([[0.5, 0.0], [0.0, 0.3], [0.2, -0.1]])
    h = t.sample_heights(base, yaw, pts)
    assert h.shape == (3, 3)
    # yaw 0: (0.5, 0) lands at x = 5.55; yaw pi/2: (0.5, 0) lands at y = 6.55 (x unchanged)
    assert h[0, 0] == pytest.approx(t.height_at(np.array([[5.55, 6.05]]))[0])
    assert h[1, 0] == pytest.approx(t.height_at(np.array([[5.05, 6.55]]))[0])
    assert h[1, 1] == pytest.approx(t.height_at(np.array([[4.75, 6.05]]))[0])
    c, s = np.cos(0.7), np.sin(0.7)
    world = np.stack([c * pts[:, 0] - s * pts[:, 1] + 9.33, s * pts[:, 0] + c * pts[:, 1] + 3.71], axis=1)
    np.testing.assert_allclose(h[2], t.height_at(world))


def test_update_levels_rules():
    rng = np.random.default_rng(0)
    levels = np.array([3, 3, 3, 0, 9, 9, 5])
    dist = np.array([4.5, 1.0, 3.0, 0.0, 5.0, 3.0, 4.0])
    cmd = np.array([1.0, 0.5, 0.1, 1.0, 1.0, 0.0, 1.0])
    new = update_levels(levels, dist, cmd, 20.0, 10, rng)
    # up (> 4 m); down (1 < 0.5 * 20 * 0.5); stay (3 > 0.1 * 20 * 0.5); clipped at 0; redrawn; stay;
    # down (4 m is not > 4, and 4 < 10)
    assert new[[0, 1, 2, 3, 5, 6]].tolist() == [4, 2, 3, 0, 9, 4]
    assert 0 <= new[4] < 10
    redrawn = update_levels(np.full(2000, 9), np.full(2000, 5.0), np.zeros(2000), 20.0, 10, rng)
    assert set(np.unique(redrawn)) == set(range(10))
    assert update_levels(np.array([2]), np.array([5.0]), np.array([10.0]), 20.0, 10, rng)[0] == 3  # up wins


def test_assign_tiles():
    levels, cols = assign_tiles(10, 4, np.random.default_rng(1))
    assert cols.tolist() == [0, 0, 0, 1, 1, 2, 2, 2, 3, 3]
    levels, _ = assign_tiles(5000, 4, np.random.default_rng(1), max_init_level=5)
    assert levels.min() == 0 and levels.max() == 5
    levels, _ = assign_tiles(500, 1, np.random.default_rng(1), max_init_level=5, num_rows=3)
    assert levels.max() == 2


def test_same_seed_same_terrain():
    a, b, c = make("obstacles", seed=7), make("obstacles", seed=7), make("obstacles", seed=8)
    np.testing.assert_array_equal(a.height_raw, b.height_raw)
    np.testing.assert_array_equal(a.origins, b.origins)
    assert not np.array_equal(a.height_raw, c.height_raw)


def _mujoco_surface(t: Terrain, xy: np.ndarray) -> np.ndarray:
    spec = t.hfield_spec()
    xml = (
        f"<mujoco><asset>{spec.asset_xml('terrain')}</asset><worldbody>{spec.geom_xml('terrain')}</worldbody></mujoco>"
    )
    model = mujoco.MjModel.from_xml_string(xml)
    t.write_hfield_data(model, mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_HFIELD, "terrain"), spec)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    geomid = np.zeros(1, np.int32)
    down = np.array([0.0, 0.0, -1.0])
    dist = [mujoco.mj_ray(model, data, np.array([x, y, 5.0]), down, None, 1, -1, geomid) for x, y in xy]
    return 5.0 - np.array(dist)


def test_mujoco_hfield_matches_height_at():
    t = make("stairs", rows=2, cols=2)
    k = np.arange(10)
    x = TILE + (3 * k + 1) * HS + 0.05  # tread middles of row 1 (d = 1 / 2)
    pts = np.concatenate([np.stack([x, np.full(10, y)], axis=1) for y in (4.05, 12.05)])  # up and down
    pts = np.concatenate([pts, [[-0.55, 3.0], [3.0, 15.5]]])  # border; first tread of a pit
    np.testing.assert_allclose(_mujoco_surface(t, pts), t.height_at(pts), atol=1e-4)
    np.testing.assert_allclose(t.height_at(pts[:10]), k * 0.14, atol=1e-6)
    np.testing.assert_allclose(t.height_at(pts[10:20]), -k * 0.14, atol=1e-6)
    assert t.height_at(pts[-1:])[0] == pytest.approx(-0.05)  # row 0 (d = 0), first tread down


def test_mujoco_hfield_matches_on_flat_cells_of_obstacles():
    t = make("obstacles", rows=2, cols=1)
    rng = np.random.default_rng(3)
    pts = rng.uniform([-1.0, -1.0], [16.0, 8.0], size=(300, 2))
    px = np.floor((pts + 1.0) / HS).astype(int)
    h = t.heights
    corners = np.stack(
        [
            h[px[:, 0], px[:, 1]],
            h[px[:, 0] + 1, px[:, 1]],
            h[px[:, 0], px[:, 1] + 1],
            h[px[:, 0] + 1, px[:, 1] + 1],
        ]
    )
    flat = np.ptp(corners, axis=0) == 0
    assert flat.sum() > 100 and np.unique(corners[0, flat]).size > 2
    np.testing.assert_allclose(_mujoco_surface(t, pts[flat]), t.height_at(pts[flat]), atol=1e-4)
    assert t.hfield_spec().pos[2] < 0  # pits below zero are offset by the geom position


def test_mujoco_plane_terrain():
    t = make("plane", rows=1, cols=1)
    spec = t.hfield_spec()
    assert spec.size[2] > 0 and not spec.data.any() and spec.pos[2] == 0.0
    np.testing.assert_allclose(_mujoco_surface(t, np.array([[1.0, 2.0], [7.5, 0.3]])), 0.0, atol=1e-6)
