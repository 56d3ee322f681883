"""Whole outputs compared byte for byte with tests/golden/ (regenerate: make golden)."""
import hoconv
from builders import animated_cube
from golden import assert_golden


def test_rom_clip_golden(tmp_path):
    out = tmp_path / "small_right_rom.glb"
    hoconv.rig_rom("small_right", out, seconds_per_dof=0.5)
    assert_golden(out, "small_right_rom.glb")


def test_khronos_copy_to_gltf_golden(tmp_path):
    from pathlib import Path
    src = Path(__file__).parent / "data" / "khronos" / "BoxAnimated.glb"
    out = tmp_path / "BoxAnimated.gltf"
    hoconv.copy(src, out)
    assert_golden(out, "BoxAnimated.gltf")


def test_built_asset_copy_golden(tmp_path):
    src = tmp_path / "cube.gltf"
    animated_cube(src, unknown_extension=True)
    out = tmp_path / "cube.glb"
    hoconv.copy(src, out)
    assert_golden(out, "cube_unknown_extension.glb")
