import math
import shutil

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from PIL import Image

from rovernav.errors import MapError, MapFileNotFound, MapFormatError
from rovernav.maps import OccupancyGrid, load_map, parse_text_grid


# --- real map_server maps ------------------------------------------------------------------------
def test_depot_loads_with_map_server_semantics(shared_maps):
    g = load_map(shared_maps / "depot.yaml")
    assert g.shape == (307, 604) and g.resolution == 0.05 and g.origin == (0.0, 0.0)
    img = np.asarray(Image.open(shared_maps / "depot.pgm"))
    # depot's free_thresh is 0.25: 205 gives p = 50/255 = 0.196 < 0.25, so 205 is *free* there
    p = (255.0 - img) / 255.0
    expected_occ = np.flipud(p > 0.65)
    assert np.array_equal(g.occupied, expected_occ)
    assert not g.unknown.any()


def test_sandbox_unknown_cells_and_flip(shared_maps):
    g = load_map(shared_maps / "tb3_sandbox.yaml")
    img = np.asarray(Image.open(shared_maps / "tb3_sandbox.pgm"))
    assert g.shape == img.shape and g.origin == (-10.0, -10.0)
    assert np.array_equal(g.unknown, np.flipud(img == 205))
    assert np.array_equal(g.occupied, np.flipud((img == 0) | (img == 205)))
    g2 = load_map(shared_maps / "tb3_sandbox.yaml", unknown_as_occupied=False)
    assert np.array_equal(g2.occupied, np.flipud(img == 0))
    # row 0 of the image is the top of the map: image pixel (0, c) is the cell at max y
    r, c = g.world_to_cell(-10.0 + 0.025, -10.0 + img.shape[0] * 0.05 - 0.025)
    assert (r, c) == (img.shape[0] - 1, 0)


def _write_map(tmp_path, yaml_text, img=None, name="m.pgm"):
    if img is not None:
        Image.fromarray(img).save(tmp_path / name)
    p = tmp_path / "m.yaml"
    p.write_text(yaml_text)
    return p


def test_trinary_scale_negate(tmp_path):
    img = np.array([[0, 254, 205, 128]], np.uint8)
    base = "image: m.pgm\nresolution: 0.5\norigin: [1.0, 2.0, 0.0]\noccupied_thresh: 0.65\nfree_thresh: 0.196\n"
    g = load_map(_write_map(tmp_path, base + "mode: trinary\n", img), unknown_as_occupied=False)
    assert g.occupied[0].tolist() == [True, False, False, False]
    assert g.unknown[0].tolist() == [False, False, True, True]
    g = load_map(_write_map(tmp_path, base + "mode: scale\n", img))
    assert g.occupied[0].tolist() == [True, False, False, False]
    assert g.cost[0, 0] == 100 and g.cost[0, 1] == 0 and 1 <= g.cost[0, 2] <= 99
    g = load_map(_write_map(tmp_path, base + "negate: 1\n", img), unknown_as_occupied=False)
    assert g.occupied[0].tolist() == [False, True, True, False]   # 205/255 = 0.80 > 0.65
    assert g.cell_to_world(0, 0) == (1.25, 2.25)


@pytest.mark.parametrize("yaml_text, needle", [
    ("image: m.pgm\nresolution: [0.05\n", "malformed YAML"),
    ("image: m.pgm\nresolution: -0.05\norigin: [0, 0, 0]\n", "'resolution' must be > 0"),
    ("image: m.pgm\nresolution: 0.05\norigin: [0, 0, 0.5]\n", "origin yaw 0.5 rad is not supported"),
    ("image: m.pgm\nresolution: 0.05\n", "missing required key 'origin'"),
    ("image: m.pgm\nresolution: 0.05\norigin: [0, 0]\n", "'origin' must be [x, y, yaw]"),
    ("image: m.pgm\nresolution: 0.05\norigin: [0, 0, 0]\nmode: fancy\n", "'mode' must be one of"),
    ("image: m.pgm\nresolution: 0.05\norigin: [0, 0, 0]\nfree_thresh: 0.9\n", "thresholds must satisfy"),
    ("image: m.pgm\nresolution: 0.05\norigin: [0, 0, 0]\ncolour: red\n", "unknown key(s) ['colour']"),
    ("- just\n- a list\n", "expected a YAML mapping"),
    ("image: m.pgm\nresolution: .nan\norigin: [0, 0, 0]\n", "'resolution' must be a finite number"),
])
def test_malformed_yaml_is_named(tmp_path, yaml_text, needle):
    p = _write_map(tmp_path, yaml_text, np.zeros((4, 4), np.uint8))
    with pytest.raises(MapFormatError) as e:
        load_map(p)
    assert needle in str(e.value) and str(p) in str(e.value)


def test_missing_files(tmp_path):
    with pytest.raises(MapFileNotFound, match="no such map file"):
        load_map(tmp_path / "nope.yaml")
    p = _write_map(tmp_path, "image: gone.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n")
    with pytest.raises(MapFileNotFound) as e:
        load_map(p)
    assert "gone.pgm" in str(e.value) and "does not exist" in str(e.value)


def test_truncated_pgm_is_refused(tmp_path, shared_maps):
    data = (shared_maps / "depot.pgm").read_bytes()
    (tmp_path / "m.pgm").write_bytes(data[:-1000])
    p = _write_map(tmp_path, "image: m.pgm\nresolution: 0.05\norigin: [0, 0, 0]\n")
    with pytest.raises(MapFormatError, match=r"image size does not match its header: 604x307"):
        load_map(p)
    (tmp_path / "m.pgm").write_bytes(b"P5\n10 10\n255\n" + bytes(50))
    with pytest.raises(MapFormatError, match="needs 100 bytes of pixels, file has 50"):
        load_map(p)
    (tmp_path / "m.pgm").write_bytes(b"hello")
    with pytest.raises(MapFormatError, match="not a PGM"):
        load_map(p)


def test_png_and_copy_of_real_map(tmp_path, shared_maps):
    img = np.asarray(Image.open(shared_maps / "depot.pgm"))
    Image.fromarray(img).save(tmp_path / "depot.png")
    shutil.copy(shared_maps / "depot.yaml", tmp_path / "d.yaml")
    text = (tmp_path / "d.yaml").read_text().replace("depot.pgm", "depot.png")
    (tmp_path / "d.yaml").write_text(text)
    assert np.array_equal(load_map(tmp_path / "d.yaml").occupied,
                          load_map(shared_maps / "depot.yaml").occupied)


def test_text_and_npy(tmp_path):
    text = "; resolution = 0.5\n; origin = -1, 2\n; goal = 1.0, 3.0\n#..\n..?\n"
    g = parse_text_grid(text, unknown_as_occupied=False)
    assert g.resolution == 0.5 and g.origin == (-1.0, 2.0) and g.meta["goal"] == (1.0, 3.0)
    assert g.occupied.tolist() == [[False, False, False], [True, False, False]]  # bottom row first
    assert g.unknown.tolist() == [[False, False, True], [False, False, False]]
    with pytest.raises(MapFormatError, match="rows have different lengths"):
        parse_text_grid("#..\n..\n")
    with pytest.raises(MapFormatError, match="unexpected character 'Z'"):
        parse_text_grid("#.Z\n")
    arr = np.array([[1, 0], [0, 0]])
    np.save(tmp_path / "m.npy", arr)
    g = load_map(tmp_path / "m.npy", resolution=0.1)
    assert g.occupied.tolist() == [[False, False], [True, False]]
    np.save(tmp_path / "bad.npy", np.zeros(3))
    with pytest.raises(MapFormatError, match="2-D"):
        load_map(tmp_path / "bad.npy")
    (tmp_path / "m.bmp").write_bytes(b"x")
    with pytest.raises(MapError, match="unsupported map file type"):
        load_map(tmp_path / "m.bmp")


# --- grid maths ----------------------------------------------------------------------------------
@settings(max_examples=50, deadline=None)
@given(st.floats(-50, 50), st.floats(-50, 50), st.floats(0.01, 2.0))
def test_world_cell_roundtrip(x, y, res):
    g = OccupancyGrid(np.zeros((10, 10), bool), res, (-3.0, 4.0))
    r, c = g.world_to_cell(x, y)
    cx, cy = g.cell_to_world(r, c)
    assert abs(cx - x) <= res / 2 + 1e-9 and abs(cy - y) <= res / 2 + 1e-9
    assert g.world_to_cell(cx, cy) == (r, c)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 10_000), st.floats(0.0, 3.0))
def test_distance_field_and_inflation_match_brute_force(seed, radius):
    rng = np.random.default_rng(seed)
    occ = rng.random((12, 15)) < 0.1
    occ[0, 0] = True
    g = OccupancyGrid(occ, 0.5)
    obst = np.argwhere(occ)
    cells = np.argwhere(np.ones_like(occ))
    d = np.sqrt(((cells[:, None, :] - obst[None, :, :]) ** 2).sum(-1)).min(1).reshape(occ.shape) * 0.5
    assert np.allclose(g.obstacle_distance, d, atol=1e-5)
    # the map's edge is an obstacle too: the ring of cells just outside the map counts
    ring = np.array([(r, c) for r in range(-1, 13) for c in range(-1, 16) if r in (-1, 12) or c in (-1, 15)])
    de = np.minimum(d, np.sqrt(((cells[:, None, :] - ring[None, :, :]) ** 2).sum(-1)).min(1).reshape(occ.shape) * 0.5)
    assert np.allclose(g.distance_field, de, atol=1e-5)
    inf = g.inflate(radius)
    assert np.array_equal(inf.occupied, occ | (de <= radius + 0.25 + 1e-9))


def test_bad_grid_values():
    with pytest.raises(ValueError, match="resolution"):
        OccupancyGrid(np.zeros((2, 2), bool), -1.0)
    with pytest.raises(ValueError, match="radius"):
        OccupancyGrid(np.zeros((2, 2), bool), 1.0).inflate(math.nan)
