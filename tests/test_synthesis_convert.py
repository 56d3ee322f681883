"""``hoconv IN OUT`` end to end on a tiny phone animation (issue 5): valid output that three.js
plays, byte-identical reruns, contact error <= 1 mm, the record in asset.extras.hoconv, a
third-party pass run in order, and bad inputs (exit 2, no output)."""
from __future__ import annotations

import json
import zipfile

import pytest

from hoconv import plugin
from hoconv.cli import main

from synthesis_fixtures import PACKAGE, tiny_phone


@pytest.fixture(scope="module")
def converted(tmp_path_factory):
    d = tmp_path_factory.mktemp("conv")
    src = tiny_phone(d / "phone.glb")
    out = d / "phone_hand.glb"
    rep = d / "report.json"
    assert main([str(src), str(out), "--package", str(PACKAGE), "--report", str(rep), "-q"]) == 0
    return d, src, out, json.loads(rep.read_text())


def test_convert_report_and_record(converted):
    import hoconv
    d, src, out, rep = converted
    m = rep["metrics"]
    assert m["contact_error_mm"] <= 1.0
    assert rep["passes"] == ["keyposes", "retarget", "interpolate", "blend"]
    assert rep["package"]["kind"] == "oracle" and len(rep["package"]["sha256"]) == 64
    rec = hoconv.read(out).summary()["hoconv"]
    assert rec["version"] == hoconv.__version__ and rec["package"]["sha256"] == rep["package"]["sha256"]
    assert rec["metrics"]["contact_error_mm"] == m["contact_error_mm"]
    assert rec["hands"][0]["side"] == "right"


def test_convert_is_byte_identical(converted, tmp_path):
    d, src, out, rep = converted
    again = tmp_path / "again.glb"
    assert main([str(src), str(again), "--package", str(PACKAGE), "-q"]) == 0
    assert again.read_bytes() == out.read_bytes()


def test_convert_is_the_same_on_one_or_several_cores(converted, tmp_path, monkeypatch, capsys):
    d, src, out, rep = converted
    one = tmp_path / "jobs1.glb"
    assert main([str(src), str(one), "--package", str(PACKAGE), "-q", "--jobs", "1"]) == 0
    assert one.read_bytes() == out.read_bytes()
    monkeypatch.setenv("HOCONV_JOBS", "3")
    three = tmp_path / "jobs3.glb"
    assert main([str(src), str(three), "--package", str(PACKAGE), "-q"]) == 0
    assert three.read_bytes() == out.read_bytes()
    capsys.readouterr()
    bad = tmp_path / "jobs0.glb"
    assert main([str(src), str(bad), "--package", str(PACKAGE), "-j", "0"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "hoconv: --jobs must be a whole number >= 1, not 0" and not bad.exists()


@pytest.mark.node
def test_output_validates_and_plays_in_three(converted):
    from clients import three_load, validate
    d, src, out, rep = converted
    v = validate(out)
    assert v["numErrors"] == 0 and v["numWarnings"] == 0, v["messages"][:5]
    scene = three_load(out)
    assert scene["ok"]
    assert any(s for s in scene["skinnedMeshes"])
    clips = scene["animations"]
    assert clips and abs(max(c["duration"] for c in clips) - 2.0) < 1e-4


def test_left_hand_passes_option_and_contacts_file(tmp_path):
    src = tiny_phone(tmp_path / "p.glb", contacts=[])
    contacts = tmp_path / "contacts.json"  # a local point on a node instead of a target node
    contacts.write_text(json.dumps([{"time": 1.6, "finger": "thumb", "node": "phone_body",
                                     "point": [0.0, 0.0086, 0.0058]}]))
    out = tmp_path / "left.glb"
    rep = tmp_path / "r.json"
    assert main([str(src), str(out), "--package", str(PACKAGE), "--hand", "left", "--passes",
                 "keyposes,retarget,interpolate", "--contacts", str(contacts), "--report", str(rep), "-q"]) == 0
    r = json.loads(rep.read_text())
    assert r["options"]["hand"] == "left" and r["passes"] == ["keyposes", "retarget", "interpolate"]
    assert len(r["metrics"]["contacts"]) == 1 and r["metrics"]["contact_error_mm"] <= 1.0
    one = tmp_path / "left1.glb"           # the mirrored retargeting: the same on one process
    assert main([str(src), str(one), "--package", str(PACKAGE), "--hand", "left", "--passes",
                 "keyposes,retarget,interpolate", "--contacts", str(contacts), "-q", "--jobs", "1"]) == 0
    assert one.read_bytes() == out.read_bytes()


def test_third_party_pass_runs_in_order(tmp_path):
    from hoconv import hookimpl
    seen = []

    def tweak(**options):
        def tweak_pass(state):
            seen.append((state.space, state.poses is None))
            return state
        return tweak_pass
    tweak.name = "tweak"
    tweak.after = "retarget"

    class ThirdParty:
        @hookimpl
        def hoconv_register_passes(self):
            return [tweak]

    pm = plugin.make_plugin_manager()
    pm.register(ThirdParty(), name="thirdparty")
    src = tiny_phone(tmp_path / "p.glb")
    rep = tmp_path / "r.json"
    with plugin.use(pm):
        assert main([str(src), str(tmp_path / "o.glb"), "--package", str(PACKAGE), "--report", str(rep), "-q"]) == 0
    assert seen == [("rig", True)]  # after retarget, before interpolate
    assert json.loads(rep.read_text())["passes"] == ["keyposes", "retarget", "tweak", "interpolate", "blend"]


def _bad_package(tmp_path, kind):
    p = tmp_path / f"{kind}.hopkg"
    if kind == "corrupt":
        p.write_bytes(b"PK\x03\x04 not really a zip")
    else:
        with zipfile.ZipFile(PACKAGE) as z, zipfile.ZipFile(p, "w") as o:
            for n in z.namelist():
                data = z.read(n)
                if n == "package.json":
                    meta = json.loads(data)
                    meta["schema"] = "hoconv.package/99"
                    data = json.dumps(meta).encode()
                o.writestr(n, data)
    return p


@pytest.mark.parametrize("case", ["unknown_object", "no_package", "corrupt", "other_version", "node_missing",
                                  "contact_outside", "unreachable", "nan_keys", "no_animation", "bad_alpha",
                                  "finger_twice"])
def test_bad_input_exit_2_no_output(tmp_path, monkeypatch, capsys, case):
    monkeypatch.delenv("HOCONV_PACKAGE_PATH", raising=False)
    src = tmp_path / "in.glb"
    args = ["--package", str(PACKAGE)]
    if case == "node_missing":
        tiny_phone(src, hinge_node="lid")
    elif case == "contact_outside":
        tiny_phone(src, contacts=[{"time": 5.0, "finger": "thumb", "target": "key_5"}])
    elif case == "unreachable":
        tiny_phone(src, contacts=[{"time": 1.6, "finger": "thumb", "node": "phone", "point": [0.0, 0.6, 0.0]}])
    elif case == "finger_twice":   # one thumb on two keys at once (0.5 ms apart: the same frame)
        tiny_phone(src, contacts=[{"time": 1.6, "finger": "thumb", "target": "key_5"},
                                  {"time": 1.6005, "finger": "thumb", "target": "key_6"}])
    elif case == "nan_keys":
        tiny_phone(src, nan=True)
    elif case == "no_animation":
        tiny_phone(src, animate=False)
    else:
        tiny_phone(src)
    if case == "unknown_object":
        args += ["--object", "nosuchnode"]
    elif case == "no_package":
        (tmp_path / "empty").mkdir()
        args = ["--packages", str(tmp_path / "empty")]
        from hoconv import package as pkgmod
        monkeypatch.setattr(pkgmod, "bundled_dirs", lambda: [])
    elif case in ("corrupt", "other_version"):
        args = ["--package", str(_bad_package(tmp_path, case))]
    elif case == "bad_alpha":
        args += ["--alpha", "-1"]
    out = tmp_path / "out.glb"
    code = main([str(src), str(out)] + args)
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert not out.exists()
    assert len(err.splitlines()) == 1 and "Traceback" not in err
    if case == "finger_twice":
        assert "thumb has two targets at once (key_5, key_6)" in err
    if case == "unreachable":
        assert "unreachable" in err
        assert main([str(src), str(out), "--allow-unreachable", "-q"] + args) == 0
        assert out.exists()


def test_fingers_touching_at_the_same_time_share_one_key_pose(tmp_path):
    """A pinch: thumb and index on two keys at the same time get one key pose with both tips on
    their targets (solved separately, the second key overrode the first: 70 mm off)."""
    import hoconv
    src = tiny_phone(tmp_path / "pinch.glb", contacts=[{"time": 1.6, "finger": "index", "target": "key_6"},
                                                       {"time": 1.6, "finger": "thumb", "target": "key_5"}])
    out = tmp_path / "out.glb"
    assert main([str(src), str(out), "--package", str(PACKAGE), "-q"]) == 0
    m = hoconv.read(out).summary()["hoconv"]["metrics"]
    assert [(c["finger"], c["target"]) for c in m["contacts"]] == [("thumb", "key_5"), ("index", "key_6")]
    assert all(c["error_mm"] <= 1.0 for c in m["contacts"]), m["contacts"]
    one = tmp_path / "one.glb"
    assert main([str(src), str(one), "--package", str(PACKAGE), "-q", "--jobs", "1"]) == 0
    assert one.read_bytes() == out.read_bytes()


def test_conversion_progress_names_each_step_and_is_quiet_in_a_pipe(tmp_path, capsys):
    """On a terminal (here forced) a line names the running step; in a pipe nothing is drawn."""
    from hoconv import api
    src = tiny_phone(tmp_path / "p.glb")
    api.convert(src, tmp_path / "a.glb", package=str(PACKAGE), progress=True)
    err = capsys.readouterr().err
    steps = [s.split("[")[0].strip() for s in err.split("\r") if s.strip()]
    assert steps == [f"convert: {n}" for n in ("track", "keyposes", "retarget", "interpolate", "blend", "metrics",
                                              "write")], steps
    assert "7/7" in err and err.endswith("\n")
    assert main([str(src), str(tmp_path / "b.glb"), "--package", str(PACKAGE)]) == 0   # stderr is not a tty
    assert capsys.readouterr().err == ""


def test_demo_converts_the_bundled_examples_side_by_side_as_one_by_one(tmp_path, capsys):
    """``hoconv demo`` (two examples here): the bundled packages found, the examples converted in
    parallel, each output and preview byte-identical to converting it on its own with one
    process, the table and demo.json listing them in order; ``--jobs 0`` is a usage error."""
    from pathlib import Path

    import hoconv
    from hoconv.package import find_package

    root = Path(__file__).resolve().parents[1]
    names = ["cup_pour", "pestle_crush"]
    info = hoconv.api.demo(tmp_path / "demo", examples=names, jobs=2, quiet=True)
    assert [r["example"] for r in info["rows"]] == names
    assert all(r["package"] == "trained" and r["contact_mm"] <= 1.0 for r in info["rows"])
    assert json.loads((tmp_path / "demo" / "demo.json").read_text()) == info["rows"]
    assert info["table"].splitlines()[2].startswith("cup_pour") and info["table"].splitlines()[3].startswith("pestle_crush")
    for name, obj in zip(names, ["cup", "pestle"]):
        alone = tmp_path / f"{name}.glb"
        hoconv.convert(root / "examples" / f"{name}.glb", alone, package=find_package(obj), allow_unreachable=True, jobs=1)
        assert (tmp_path / "demo" / f"{name}.glb").read_bytes() == alone.read_bytes()
        hoconv.preview(alone, tmp_path / f"{name}.png", frames=6)
        assert (tmp_path / "demo" / f"{name}.png").read_bytes() == (tmp_path / f"{name}.png").read_bytes()
    assert main(["demo", "-o", str(tmp_path / "bad"), "--jobs", "0"]) == 2
    assert "--jobs must be a whole number >= 1, not 0" in capsys.readouterr().err
    assert not (tmp_path / "bad").exists()
