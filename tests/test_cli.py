import json
import subprocess
import sys

import hoconv
from hoconv.cli import main
from builders import animated_cube


def test_version(capsys):
    try:
        main(["--version"])
    except SystemExit as e:
        assert e.code == 0
    assert capsys.readouterr().out.strip() == f"hoconv {hoconv.__version__}"


def test_bare_form_is_convert(tmp_path, capsys, monkeypatch):
    # a cube has no package: the bare form runs convert, which says so on one line (exit 2)
    monkeypatch.delenv("HOCONV_PACKAGE_PATH", raising=False)
    from hoconv import package as pkgmod
    monkeypatch.setattr(pkgmod, "bundled_dirs", lambda: [])
    src = tmp_path / "in.glb"
    animated_cube(src)
    (tmp_path / "none").mkdir()
    assert main([str(src), str(tmp_path / "out.glb"), "--packages", str(tmp_path / "none")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "no package for object 'cube'" in err
    assert not (tmp_path / "out.glb").exists()


def test_usage_errors_are_one_line_exit_2(capsys):
    try:
        main(["copy", "only-one-arg"])
    except SystemExit as e:
        assert e.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "error:" in err


def test_inspect_text_and_json(tmp_path, capsys):
    src = tmp_path / "in.gltf"
    animated_cube(src, times=(0.0, 1.0, 2.5))
    assert main(["inspect", str(src)]) == 0
    out = capsys.readouterr().out
    assert "animation 'move': 0.000-2.500 s (2.500 s)" in out
    assert "hoconv object: node 'cube' -> 'cube'" in out
    assert main(["inspect", "--json", str(src)]) == 0
    data = json.loads(capsys.readouterr().out)
    assert data["animations"][0]["duration"] == 2.5
    assert data["objects"] == [{"node": "cube", "object": "cube"}]
    assert data["nodes"][0]["hoconv"] == {"object": "cube"}


def test_quiet_prints_nothing_on_success(tmp_path):
    src = tmp_path / "in.glb"
    animated_cube(src)
    r = subprocess.run([sys.executable, "-m", "hoconv", "copy", "-q", str(src), str(tmp_path / "o.glb")],
                       capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout == "" and r.stderr == ""
    r = subprocess.run([sys.executable, "-m", "hoconv", "copy", str(src), str(tmp_path / "o2.glb")],
                       capture_output=True, text=True)
    assert r.returncode == 0 and "wrote" in r.stdout


def test_api_errors_match_cli_messages(tmp_path, capsys):
    bad = tmp_path / "bad.glb"
    bad.write_bytes(b"glTF\x02\x00\x00\x00")
    try:
        hoconv.copy(bad, tmp_path / "o.glb")
    except hoconv.HoconvError as e:
        api_msg = str(e)
    assert main(["copy", str(bad), str(tmp_path / "o.glb")]) == 2
    assert capsys.readouterr().err.strip() == f"hoconv: {api_msg}"
