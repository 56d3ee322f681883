"""The object package contract: deterministic bytes, verified checksums, clear refusals."""
import io
import json
import zipfile

import numpy as np
import pytest

from hoconv import package as P
from hoconv.errors import PackageError


def _pkg(**kw):
    meta = {"object": "thing", "articulations": [{"name": "hinge", "type": "revolute", "axis": [1, 0, 0]}],
            "states": [{"name": "closed"}, {"name": "open"}],
            "transitions": [{"from": "closed", "to": "open", "hand_intervals": [{"start": -0.3, "end": 0.2}]}],
            "provenance": {"capture": "c", "tool_version": "0.1.0"}}
    meta.update(kw)
    return P.ObjectPackage(meta, {"prior/closed/angles": np.arange(40.0).reshape(2, 20),
                                  "states": np.array([0, 0, 1], dtype=np.int16)},
                           {"closed": b"glTF-fake-closed", "open": b"glTF-fake-open"})


def test_roundtrip_and_determinism(tmp_path):
    a, b = tmp_path / "a.hopkg", tmp_path / "b.hopkg"
    P.save(_pkg(), a)
    P.save(_pkg(), b)
    assert a.read_bytes() == b.read_bytes()
    got = P.load(a)
    assert got.object_id == "thing" and got.meta["schema"] == P.SCHEMA
    assert np.array_equal(got.arrays["prior/closed/angles"], np.arange(40.0).reshape(2, 20))
    assert got.arrays["states"].dtype == np.int16
    assert got.meshes == {"closed": b"glTF-fake-closed", "open": b"glTF-fake-open"}
    assert got.summary()["arrays"] == {"prior/closed/angles": [2, 20], "states": [3]}
    assert len(got.sha256) == 64


def _rewrite(src, dst, change):
    zin = zipfile.ZipFile(src)
    members = {n: zin.read(n) for n in zin.namelist()}
    change(members)
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        for n, d in members.items():
            z.writestr(n, d)
    dst.write_bytes(buf.getvalue())


@pytest.mark.parametrize("change,msg", [
    (lambda m: m.__setitem__("meshes/open.glb", b"tampered"), "'meshes/open.glb' fails its SHA-256 check"),
    (lambda m: m.pop("arrays.npz"), "'arrays.npz' is missing"),
    (lambda m: m.__setitem__("extra.bin", b"x"), "unlisted member 'extra.bin'"),
    (lambda m: m.__setitem__("package.json", json.dumps({**json.loads(m["package.json"]), "schema": "hoconv.package/0"}).encode()),
     "schema 'hoconv.package/0' is not supported"),
    (lambda m: m.__setitem__("package.json", b"{nope"), "package.json is not valid JSON"),
])
def test_refuses_corrupt_or_foreign_packages(tmp_path, change, msg):
    good = tmp_path / "good.hopkg"
    P.save(_pkg(), good)
    bad = tmp_path / "bad.hopkg"
    _rewrite(good, bad, change)
    with pytest.raises(PackageError, match=msg.replace("(", r"\(").replace(")", r"\)")) as e:
        P.load(bad)
    assert str(bad) in str(e.value) and "\n" not in str(e.value)


def test_not_a_zip(tmp_path):
    f = tmp_path / "x.hopkg"
    f.write_bytes(b"hello")
    with pytest.raises(PackageError, match="not a zip file"):
        P.load(f)


def test_no_pickles():
    with pytest.raises(ValueError, match="no pickles"):
        P.ObjectPackage({"object": "x"}, {"bad": np.array([object()], dtype=object)})


def test_lookup_order(tmp_path, monkeypatch):
    d1, d2, d3 = (tmp_path / n for n in ("d1", "d2", "env"))
    for d in (d1, d2, d3):
        d.mkdir()
    P.save(_pkg(), d2 / "thing.hopkg")
    P.save(_pkg(), d3 / "thing.hopkg")
    monkeypatch.setenv("HOCONV_PACKAGE_PATH", str(d3))
    assert P.find_package("thing", packages=[d1, d2]) == d2 / "thing.hopkg"
    assert P.find_package("thing") == d3 / "thing.hopkg"
    explicit = tmp_path / "mine.hopkg"
    P.save(_pkg(), explicit)
    assert P.find_package("thing", package=explicit, packages=[d2]) == explicit
    monkeypatch.delenv("HOCONV_PACKAGE_PATH")
    with pytest.raises(PackageError, match="no package for object 'ghost'"):
        P.find_package("ghost", packages=[d1])


def test_inspect_package(tmp_path, cli):
    f = tmp_path / "thing.hopkg"
    P.save(_pkg(), f)
    rc, out, err = cli("inspect", f)
    assert rc == 0, err
    assert "hoconv package hoconv.package/1 for object 'thing'" in out
    assert "transition 'closed' -> 'open'" in out and "hand interval -0.300 .. +0.200 s" in out
    rc, out, err = cli("inspect", "--json", f)
    assert json.loads(out)["transitions"][0]["hand_intervals"] == [{"start": -0.3, "end": 0.2}]
    (tmp_path / "bad.hopkg").write_bytes(b"zip?")
    rc, out, err = cli("inspect", tmp_path / "bad.hopkg")
    assert rc == 2 and "not a zip file" in err
