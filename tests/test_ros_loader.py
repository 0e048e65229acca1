"""ROS map_server YAML + image loading on maps whose pixels the tests control."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from beliefloc_gym import builtin_map, load_map
from beliefloc_gym.maps import load_ros_map

SHARED_MAPS = Path(__file__).resolve().parents[2] / "shared" / "maps"

# Grey levels, top image row first. With p = (255 - v) / 255 and the ROS defaults
# occupied_thresh = 0.65, free_thresh = 0.196:
#   0 -> p 1.0 (O)   254 -> 0.004 (F)   205 -> 0.19608 (U: just above free_thresh)
#   100 -> 0.608 (U)  255 -> 0 (F)  80 -> 0.686 (O)  210 -> 0.176 (F)
PIXELS = np.array([
    [0, 254, 205, 100],
    [255, 0, 80, 210],
    [254, 254, 0, 205],
], dtype=np.uint8)

# Hand-labelled classes of PIXELS (top row first): O occupied, F free, U unknown.
LABELS_DEFAULT = ["OFUU",
                  "FOOF",
                  "FFOU"]
# negate: 1 -> p = v / 255: 0 -> 0 (F), 254 -> .996 (O), 205 -> .804 (O), 100 -> .392 (U),
# 255 -> 1 (O), 80 -> .314 (U), 210 -> .824 (O)
LABELS_NEGATE = ["FOOU",
                 "OFUO",
                 "OOFO"]
# occupied_thresh 0.9, free_thresh 0.5: 205 -> .196 (F), 100 -> .608 (U), 80 -> .686 (U)
LABELS_CUSTOM = ["OFFU",
                 "FOUF",
                 "FFOF"]


def _grid_from_labels(labels: list[str], unknown: int = 1) -> np.ndarray:
    """Expected grid: labels are image rows (top first) -> flip so row 0 is the bottom."""
    value = {"O": 1, "F": 0, "U": unknown}
    return np.array([[value[ch] for ch in row] for row in labels], dtype=np.uint8)[::-1]


def _write_map(folder: Path, pixels: np.ndarray, *, name: str = "m", fmt: str = "pgm",
               image_field: str | None = None, mode: str | None = None, **yaml_fields) -> Path:
    """Write ``pixels`` as an image and a ROS YAML naming it; return the YAML path."""
    folder.mkdir(parents=True, exist_ok=True)
    img_name = f"{name}.{fmt}"
    Image.fromarray(pixels).save(folder / img_name)
    fields = {"image": image_field or img_name, "resolution": 0.1, "origin": "[0.0, 0.0, 0.0]",
              "negate": 0, "occupied_thresh": 0.65, "free_thresh": 0.196, **yaml_fields}
    if mode is not None:
        fields["mode"] = mode
    text = "".join(f"{k}: {v}\n" for k, v in fields.items())
    yaml_path = folder / f"{name}.yaml"
    yaml_path.write_text(text)
    return yaml_path


def _ros_reference(v: np.ndarray, occ: float = 0.65, free: float = 0.196,
                   negate: bool = False) -> np.ndarray:
    """ROS trinary classification written from the map_server docs: 1 occ, 0 free, -1 unknown."""
    v = v.astype(np.float64)
    if negate:
        v = 255.0 - v
    p = (255.0 - v) / 255.0
    out = np.full(v.shape, -1, dtype=np.int64)
    out[p > occ] = 1
    out[p < free] = 0
    return out


class TestTrinary:
    @pytest.mark.parametrize("fmt", ["pgm", "png"])
    def test_default_thresholds(self, tmp_path, fmt):
        m = load_ros_map(_write_map(tmp_path, PIXELS, fmt=fmt))
        np.testing.assert_array_equal(m.grid, _grid_from_labels(LABELS_DEFAULT))
        assert m.cell_size == pytest.approx(0.1) and m.origin == (0.0, 0.0)

    def test_unknown_as_free(self, tmp_path):
        path = _write_map(tmp_path, PIXELS)
        m = load_ros_map(path, unknown="free")
        np.testing.assert_array_equal(m.grid, _grid_from_labels(LABELS_DEFAULT, unknown=0))
        np.testing.assert_array_equal(load_map(path, unknown="free").grid, m.grid)
        with pytest.raises(ValueError, match="unknown"):
            load_ros_map(path, unknown="maybe")

    def test_negate(self, tmp_path):
        m = load_ros_map(_write_map(tmp_path, PIXELS, negate=1))
        np.testing.assert_array_equal(m.grid, _grid_from_labels(LABELS_NEGATE))

    def test_custom_thresholds(self, tmp_path):
        m = load_ros_map(_write_map(tmp_path, PIXELS, occupied_thresh=0.9, free_thresh=0.5))
        np.testing.assert_array_equal(m.grid, _grid_from_labels(LABELS_CUSTOM))

    def test_thresholds_are_strict(self, tmp_path):
        # v = 102 -> p = 153/255 = 0.6 exactly; v = 204 -> p = 51/255 = 0.2 exactly
        px = np.array([[102, 204, 101, 205]], dtype=np.uint8)
        m = load_ros_map(_write_map(tmp_path, px, occupied_thresh=0.6, free_thresh=0.2),
                         unknown="free")
        # 102 and 204 sit exactly on a threshold: neither occupied (p > occ) nor free
        # (p < free) -> unknown -> free here; 101 -> p .604 occupied; 205 -> p .196 free
        np.testing.assert_array_equal(m.grid, [[0, 0, 1, 0]])
        m = load_ros_map(_write_map(tmp_path, px, occupied_thresh=0.6, free_thresh=0.2))
        np.testing.assert_array_equal(m.grid, [[1, 1, 1, 0]])

    def test_random_pixels_match_reference(self, tmp_path, rng):
        px = rng.integers(0, 256, size=(17, 23), dtype=np.uint8)
        for negate, occ, free in [(0, 0.65, 0.196), (1, 0.65, 0.196), (0, 0.8, 0.3)]:
            ref = _ros_reference(px, occ, free, bool(negate))[::-1]
            path = _write_map(tmp_path, px, negate=negate, occupied_thresh=occ, free_thresh=free)
            np.testing.assert_array_equal(load_ros_map(path).grid, (ref != 0).astype(np.uint8))
            np.testing.assert_array_equal(load_ros_map(path, unknown="free").grid,
                                          (ref == 1).astype(np.uint8))

    def test_colour_png_uses_mean_of_channels(self, tmp_path):
        rgb = np.zeros((1, 3, 3), dtype=np.uint8)
        rgb[0, 0] = (255, 255, 0)     # mean 170 -> p .333 -> unknown
        rgb[0, 1] = (255, 255, 255)   # free
        rgb[0, 2] = (60, 0, 0)        # mean 20 -> occupied
        m = load_ros_map(_write_map(tmp_path, rgb, fmt="png"), unknown="free")
        np.testing.assert_array_equal(m.grid, [[0, 0, 1]])


    def test_trinary_averages_alpha_in_as_ros_does(self, tmp_path):
        # ROS 1 map_server (avg_channels = n_channels in trinary) and nav2 (alpha pushed onto
        # R, G, B "to preserve existing behavior") classify the mean of R, G, B and alpha: a
        # transparent white pixel is p = 0.25, unknown, and opaque grey 50 is p = 0.603,
        # unknown; the loader read both from R, G, B alone (free; p .804 occupied).
        rgba = np.zeros((1, 4, 4), dtype=np.uint8)
        rgba[0, 0] = (255, 255, 255, 0)     # mean 191.25 -> p .25 -> unknown
        rgba[0, 1] = (0, 0, 0, 255)         # mean 63.75 -> p .75 -> occupied
        rgba[0, 2] = (255, 255, 255, 255)   # free
        rgba[0, 3] = (50, 50, 50, 255)      # mean 101.25 -> p .603 -> unknown
        path = _write_map(tmp_path, rgba, fmt="png")
        np.testing.assert_array_equal(load_ros_map(path, unknown="free").grid, [[0, 1, 0, 0]])
        np.testing.assert_array_equal(load_ros_map(path).grid, [[1, 1, 0, 1]])
        # negate inverts the same mean: 63.75 -> p .25 unknown, 191.25 -> p .75 occupied
        path = _write_map(tmp_path, rgba, fmt="png", negate=1)
        np.testing.assert_array_equal(load_ros_map(path, unknown="free").grid, [[1, 0, 1, 0]])
        la = np.array([[[0, 255], [255, 0], [255, 255]]], dtype=np.uint8)   # grey + alpha: (L, L, L, A)
        path = _write_map(tmp_path, la, fmt="png")
        np.testing.assert_array_equal(load_ros_map(path, unknown="free").grid, [[1, 0, 0]])
        np.testing.assert_array_equal(load_ros_map(path).grid, [[1, 1, 0]])


class TestModes:
    def test_scale(self, tmp_path):
        # In-between pixels get occupancy 1 + 98 r, r = (p - free) / (occ - free), and count
        # as occupied from 50 (r >= 1/2): v 146 -> p .4275 -> r .510 (O); v 148 -> p .4196 ->
        # r .492 (F); 205 -> ~0 (F); 100 -> .907 (O). Clear pixels keep their trinary class.
        px = np.array([[146, 148, 205, 100],
                       [0, 255, 254, 80]], dtype=np.uint8)
        m = load_ros_map(_write_map(tmp_path, px, mode="scale"))
        np.testing.assert_array_equal(m.grid, [[1, 0, 0, 1], [1, 0, 0, 1]])
        # the same image in trinary mode: the middle values are unknown
        m = load_ros_map(_write_map(tmp_path, px, mode="trinary"), unknown="free")
        np.testing.assert_array_equal(m.grid, [[1, 0, 0, 1], [0, 0, 0, 0]])

    def test_scale_half_way_pixel_is_occupied_as_in_ros(self):
        # ROS 1 stores 1 + 98 * 0.5 = 50 for it, occupied; 99 * 0.5 = 49.5 made it free
        from beliefloc_gym.maps import ros_occupancy

        grey = np.array([[153.0, 154.0, 152.0]])   # p = 0.4 (r = 1/2), just below, just above
        grid = ros_occupancy((grey, None), occupied_thresh=0.6, free_thresh=0.2, mode="scale")
        np.testing.assert_array_equal(grid, [[1, 0, 1]])

    def test_scale_transparent_in_between_pixels_are_unknown(self, tmp_path):
        la = np.zeros((1, 3, 2), dtype=np.uint8)
        la[0, 0] = (146, 0)     # in-between grey, fully transparent -> unknown
        la[0, 1] = (146, 255)   # same grey, opaque -> scaled 50.5 -> occupied
        la[0, 2] = (255, 255)   # white, opaque -> free
        path = _write_map(tmp_path, la, fmt="png", mode="scale")
        np.testing.assert_array_equal(load_ros_map(path, unknown="free").grid, [[0, 1, 0]])
        np.testing.assert_array_equal(load_ros_map(path).grid, [[1, 1, 0]])

    def test_raw(self, tmp_path):
        # raw: the grey level is the occupancy in percent; > 100 is unknown
        px = np.array([[0, 19, 20, 65, 66, 100, 101, 255]], dtype=np.uint8)
        path = _write_map(tmp_path, px, mode="raw")
        #                      0  19  20  65  66 100 101 255
        expected_unknown_free = [0, 0, 0, 0, 1, 1, 0, 0]
        expected_unknown_occ = [0, 0, 1, 1, 1, 1, 1, 1]
        np.testing.assert_array_equal(load_ros_map(path, unknown="free").grid,
                                      [expected_unknown_free])
        np.testing.assert_array_equal(load_ros_map(path).grid, [expected_unknown_occ])

    def test_raw_ignores_negate_as_nav2_does(self, tmp_path):
        # nav2's map_io uses the unnegated grey level in raw mode (ROS 1 map_server would
        # negate it first); the loader follows nav2
        px = np.array([[0, 19, 66, 100, 101, 255]], dtype=np.uint8)
        plain = load_ros_map(_write_map(tmp_path / "a", px, mode="raw"), unknown="free")
        negated = load_ros_map(_write_map(tmp_path / "b", px, mode="raw", negate=1),
                               unknown="free")
        np.testing.assert_array_equal(negated.grid, plain.grid)
        np.testing.assert_array_equal(plain.grid, [[0, 0, 1, 1, 0, 0]])

    def test_bad_mode(self, tmp_path):
        with pytest.raises(ValueError, match="mode"):
            load_ros_map(_write_map(tmp_path, PIXELS, mode="fuzzy"))


class TestGeometry:
    def test_origin_and_resolution(self, tmp_path):
        path = _write_map(tmp_path, PIXELS, resolution=0.25, origin="[-1.5, 2.0, 0.0]")
        m = load_ros_map(path)
        assert m.cell_size == 0.25 and m.origin == (-1.5, 2.0)
        assert m.center_of(0, 0) == pytest.approx((-1.5 + 0.125, 2.0 + 0.125))
        assert m.extent == pytest.approx((-1.5, -1.5 + 4 * 0.25, 2.0, 2.0 + 3 * 0.25))

    def test_vertical_flip(self, tmp_path):
        px = np.full((5, 4), 255, dtype=np.uint8)
        px[0, 0] = 0   # top-left pixel: highest y, lowest x
        px[4, 3] = 0   # bottom-right pixel: lowest y, highest x
        m = load_ros_map(_write_map(tmp_path, px, resolution=0.5, origin="[10.0, 20.0, 0]"))
        assert m.grid[4, 0] == 1 and m.grid[0, 3] == 1 and m.grid.sum() == 2
        assert not m.is_free_point(10.0 + 0.25, 20.0 + 5 * 0.5 - 0.25)  # top-left in the world
        assert not m.is_free_point(10.0 + 4 * 0.5 - 0.25, 20.0 + 0.25)  # bottom-right
        assert m.is_free_point(10.0 + 0.25, 20.0 + 0.25)

    def test_relative_image_path_resolves_next_to_the_yaml(self, tmp_path, monkeypatch):
        folder = tmp_path / "maps"
        (folder / "img").mkdir(parents=True)
        Image.fromarray(PIXELS).save(folder / "img" / "site.pgm")
        yaml_path = _write_map(folder, PIXELS, name="site", image_field="img/site.pgm")
        (folder / "site.pgm").unlink()  # only img/site.pgm remains
        elsewhere = tmp_path / "elsewhere"
        elsewhere.mkdir()
        monkeypatch.chdir(elsewhere)
        m = load_map(yaml_path)
        np.testing.assert_array_equal(m.grid, _grid_from_labels(LABELS_DEFAULT))

    def test_absolute_image_path(self, tmp_path):
        Image.fromarray(PIXELS).save(tmp_path / "abs.png")
        yaml_path = _write_map(tmp_path / "sub", PIXELS, image_field=str(tmp_path / "abs.png"))
        np.testing.assert_array_equal(load_ros_map(yaml_path).grid, _grid_from_labels(LABELS_DEFAULT))

    def test_load_map_resamples_ros_maps(self, tmp_path):
        px = np.full((4, 4), 255, dtype=np.uint8)
        px[0, 0] = 0
        m = load_map(_write_map(tmp_path, px, resolution=0.1), cell_size=0.2)
        assert m.cell_size == pytest.approx(0.2)
        np.testing.assert_array_equal(m.grid, [[0, 0], [1, 0]])


class TestPlainImages:
    def test_image_file_uses_ros_defaults(self, tmp_path):
        Image.fromarray(PIXELS).save(tmp_path / "plain.png")
        m = load_map(tmp_path / "plain.png", source_cell_size=0.5, origin=(1.0, 1.0))
        np.testing.assert_array_equal(m.grid, _grid_from_labels(LABELS_DEFAULT))
        assert m.cell_size == 0.5 and m.origin == (1.0, 1.0)


class TestLseArena:
    def test_shared_yaml_equals_builtin(self):
        path = SHARED_MAPS / "lse_arena.yaml"
        if not path.exists():
            pytest.skip(f"{path} not present (needs ../shared beside the repo)")
        m = load_map(path)
        b = builtin_map("lse-arena")
        assert m == b
        assert m.cell_size == pytest.approx(0.05) and m.origin == (0.0, 0.0)
        # independent check against the raw pixels with the ROS defaults
        with Image.open(SHARED_MAPS / "lse_arena.pgm") as img:
            px = np.asarray(img.convert("L"))
        ref = _ros_reference(px)[::-1]
        np.testing.assert_array_equal(m.grid, (ref != 0).astype(np.uint8))
        assert 0 < m.n_free < m.grid.size


def _png16_with_transparency(levels: np.ndarray, transparent: int) -> bytes:
    """A 16-bit greyscale PNG of ``levels`` with a tRNS chunk marking ``transparent``."""
    import struct
    import zlib

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
    h, w = levels.shape
    rows = b"".join(b"\x00" + levels[r].astype(">u2").tobytes() for r in range(h))   # filter 0 per row
    return (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 16, 0, 0, 0, 0))
            + chunk(b"tRNS", struct.pack(">H", transparent)) + chunk(b"IDAT", zlib.compress(rows))
            + chunk(b"IEND", b""))


class TestBadInput:
    def test_invalid_yaml_syntax(self, tmp_path):
        p = tmp_path / "bad.yaml"
        p.write_text("image: [unclosed\nresolution: 0.1\n")
        with pytest.raises(ValueError, match="YAML"):
            load_ros_map(p)

    def test_binary_garbage_yaml(self, tmp_path):
        p = tmp_path / "bin.yaml"
        p.write_bytes(b"\xff\xfe\x00\x81\x93garbage")
        with pytest.raises(ValueError):
            load_map(p)

    def test_yaml_not_a_mapping(self, tmp_path):
        p = tmp_path / "list.yaml"
        p.write_text("- 1\n- 2\n")
        with pytest.raises(ValueError, match="mapping"):
            load_ros_map(p)

    def test_missing_yaml_file(self, tmp_path):
        with pytest.raises(ValueError, match="cannot read"):
            load_ros_map(tmp_path / "nothing.yaml")

    @pytest.mark.parametrize("key", ["image", "resolution", "origin"])
    def test_missing_keys(self, tmp_path, key):
        path = _write_map(tmp_path, PIXELS)
        lines = [ln for ln in path.read_text().splitlines() if not ln.startswith(key + ":")]
        path.write_text("\n".join(lines) + "\n")
        with pytest.raises(ValueError, match=key):
            load_ros_map(path)

    def test_missing_image(self, tmp_path):
        path = _write_map(tmp_path, PIXELS, image_field="gone.pgm")
        with pytest.raises(ValueError, match="does not exist"):
            load_ros_map(path)

    @pytest.mark.parametrize("data", [b"P5\n4 3\n255\n\x00", b"not an image at all", b""])
    def test_corrupt_image(self, tmp_path, data):
        path = _write_map(tmp_path, PIXELS)
        (tmp_path / "m.pgm").write_bytes(data)
        with pytest.raises(ValueError, match="cannot read map image"):
            load_ros_map(path)

    @pytest.mark.parametrize("error", [ValueError, SyntaxError, OSError])
    def test_any_pillow_read_error_is_a_clear_error(self, tmp_path, monkeypatch, error):
        # Pillow 10.0 raises ValueError("buffer is not large enough") for a truncated PGM
        # where newer releases raise OSError; whichever it raises, the user gets our message.
        from PIL import PpmImagePlugin

        path = _write_map(tmp_path, PIXELS)

        def broken_load(self):
            raise error("broken")

        monkeypatch.setattr(PpmImagePlugin.PpmImageFile, "load", broken_load)
        with pytest.raises(ValueError, match="cannot read map image"):
            load_ros_map(path)

    def test_corrupt_plain_image(self, tmp_path):
        (tmp_path / "x.png").write_bytes(b"\x89PNG\r\n\x1a\n broken")
        with pytest.raises(ValueError, match="cannot read map image"):
            load_map(tmp_path / "x.png")

    def test_16_bit_image_rejected(self, tmp_path):
        path = _write_map(tmp_path, PIXELS, fmt="png")
        Image.fromarray(np.full((3, 4), 40000, dtype=np.uint16)).save(tmp_path / "m.png")
        with pytest.raises(ValueError, match="8-bit"):
            load_ros_map(path)

    def test_16_bit_image_with_transparency_rejected(self, tmp_path):
        # a tRNS chunk sent it down the RGBA path, which clips 16-bit levels to 255: a
        # 16-bit map read as walls at level 0 and free space everywhere else, silently
        path = _write_map(tmp_path, PIXELS, fmt="png")
        levels = (np.arange(12).reshape(3, 4) * 5000).astype(np.uint16)
        # written chunk by chunk: Pillow 10.0 (the oldest supported) cannot save one
        (tmp_path / "m.png").write_bytes(_png16_with_transparency(levels, transparent=0))
        with Image.open(tmp_path / "m.png") as img:
            assert (img.mode == "I" or img.mode.startswith("I;16")) and "transparency" in img.info   # "I" in Pillow 10
        with pytest.raises(ValueError, match="8-bit"):
            load_ros_map(path)

    @pytest.mark.parametrize("yaw", ["0.5", "-3.14"])
    def test_nonzero_yaw(self, tmp_path, yaw):
        path = _write_map(tmp_path, PIXELS, origin=f"[0.0, 0.0, {yaw}]")
        with pytest.raises(ValueError, match="yaw"):
            load_ros_map(path)

    @pytest.mark.parametrize("field, value, match", [
        ("resolution", "0", "resolution"),
        ("resolution", "-0.05", "resolution"),
        ("resolution", "fast", "malformed"),
        ("origin", "[1.0]", "origin"),
        ("origin", "[.nan, 0, 0]", "origin"),
        ("origin", "12", "malformed"),
        ("negate", "maybe", "malformed"),
        ("occupied_thresh", "0.1", "free_thresh"),
        ("free_thresh", "1.5", "free_thresh"),
        ("resolution", "1" + "0" * 400, "resolution"),   # an int beyond float64: was OverflowError
        ("occupied_thresh", "1" + "0" * 400, "occupied_thresh"),
    ])
    def test_malformed_fields(self, tmp_path, field, value, match):
        path = _write_map(tmp_path, PIXELS, **{field: value})
        with pytest.raises(ValueError, match=match):
            load_ros_map(path)

    @pytest.mark.parametrize("field, value", [
        ("origin", "'12'"),              # a string is not a list (it once read as (1.0, 2.0))
        ("origin", "{x: 1, y: 2}"),
        ("origin", "[1.0, 2.0, 0.0, 4.0]"),
        ("origin", "[1.0, true]"),
        ("origin", "[1.0, east]"),
        ("negate", "0.7"),               # once silently False
        ("negate", "2"),
        ("negate", "'1'"),
        ("resolution", "true"),          # once 1.0
        ("resolution", "[0.05]"),
        ("resolution", ".inf"),
        ("occupied_thresh", "true"),
        ("free_thresh", "low"),
        ("free_thresh", "-0.1"),
        ("mode", "5"),
        ("mode", "[trinary]"),
        ("image", "123"),
        ("image", "''"),
        ("image", "[m.pgm]"),
    ])
    def test_wrongly_typed_fields_name_the_file_and_field(self, tmp_path, field, value):
        path = _write_map(tmp_path, PIXELS, **{field: value})
        with pytest.raises(ValueError, match=field) as info:
            load_ros_map(path)
        assert str(path) in str(info.value)

    @pytest.mark.parametrize("negate, labels", [("true", LABELS_NEGATE), ("false", LABELS_DEFAULT),
                                                ("1", LABELS_NEGATE), ("0", LABELS_DEFAULT)])
    def test_negate_accepts_0_1_true_false(self, tmp_path, negate, labels):
        m = load_ros_map(_write_map(tmp_path, PIXELS, negate=negate))
        np.testing.assert_array_equal(m.grid, _grid_from_labels(labels))

    def test_numbers_pyyaml_reads_as_text(self, tmp_path):
        # PyYAML (YAML 1.1) loads 5e-2 and 1e0 as strings; map_server reads them as numbers
        path = _write_map(tmp_path, PIXELS, resolution="5e-2", origin="[1e0, -2, 0]")
        m = load_ros_map(path)
        assert m.cell_size == pytest.approx(0.05) and m.origin == (1.0, -2.0)

    def test_two_element_origin(self, tmp_path):
        m = load_ros_map(_write_map(tmp_path, PIXELS, origin="[0.5, -1]"))
        assert m.origin == (0.5, -1.0)

    def test_all_occupied_map(self, tmp_path):
        path = _write_map(tmp_path, np.zeros((3, 3), dtype=np.uint8))
        with pytest.raises(ValueError, match="no free cell"):
            load_map(path)
