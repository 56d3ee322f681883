"""The plugin system: built-ins are plugins; third-party plugins load from the entry-point group."""
import json
import os
import subprocess
import sys
import textwrap

import pytest

import hoconv
from hoconv import plugin
from hoconv.cli import main

PLUGIN_SRC = textwrap.dedent('''
    """A throwaway third-party hoconv plugin: reads '.thing' files as glTF JSON."""
    from pathlib import Path
    from hoconv import hookimpl
    from hoconv.asset import FormatInfo

    CALLS = []

    @hookimpl
    def hoconv_asset_formats():
        return [FormatInfo("thing", (".thing",), True, False, "test format")]

    @hookimpl
    def hoconv_read_asset(path, options):
        CALLS.append(str(path))
        if Path(path).suffix != ".thing":
            return None
        from hoconv_plugins.gltf.asset import GltfAsset
        from hoconv_plugins.gltf.document import GltfDocument
        import json
        return GltfAsset(GltfDocument(json.loads(Path(path).read_text()), []), Path(path))
''')


@pytest.fixture
def third_party(tmp_path, monkeypatch):
    """Install a plugin module + dist-info with a 'hoconv' entry point onto sys.path."""
    (tmp_path / "thingplug.py").write_text(PLUGIN_SRC)
    dist = tmp_path / "thingplug-1.2.3.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: thingplug\nVersion: 1.2.3\n")
    (dist / "entry_points.txt").write_text("[hoconv]\nthing = thingplug\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    sys.modules.pop("thingplug", None)
    pm = plugin.make_plugin_manager()
    with plugin.use(pm):
        yield tmp_path
    sys.modules.pop("thingplug", None)


def test_builtins_are_registered_by_entry_point_name():
    pm = plugin.make_plugin_manager(load_entrypoints=False)
    names = {n for n, _ in pm.list_name_plugin()}
    assert {"gltf", "rigs", "preview"} <= names
    # the installed distribution declares the same names in the 'hoconv' group
    from importlib.metadata import entry_points
    eps = {ep.name: ep.value for ep in entry_points(group="hoconv")}
    for name, module in plugin.DEFAULT_PLUGINS:
        assert eps.get(name) == module


def test_third_party_plugin_is_loaded_and_called(third_party):
    f = third_party / "x.thing"
    f.write_text(json.dumps({"asset": {"version": "2.0"}, "nodes": [{"name": "n"}]}))
    asset = hoconv.read(f)
    import thingplug
    assert str(f) in thingplug.CALLS
    assert asset.node_names() == ["n"]
    info = {p["name"]: p for p in plugin.describe_plugins()}
    assert info["thing"]["version"] == "1.2.3"
    assert info["thing"]["distribution"] == "thingplug"
    assert "hoconv_read_asset" in info["thing"]["hooks"]


def test_unknown_type_lists_readable_extensions(tmp_path, capsys):
    f = tmp_path / "x.xyz"
    f.write_text("hello")
    assert main(["copy", str(f), str(tmp_path / "o.glb")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and str(f) in err and "unsupported file type '.xyz'" in err and ".glb" in err


def test_plugins_command_lists_name_version_hooks(third_party, capsys):
    assert main(["plugins", "--json"]) == 0
    data = json.loads(capsys.readouterr().out)
    by = {p["name"]: p for p in data}
    assert by["gltf"]["version"] == hoconv.__version__
    assert "hoconv_write_asset" in by["gltf"]["hooks"]
    assert by["thing"]["version"] == "1.2.3"


def test_plugins_command_in_subprocess_sees_entry_point(tmp_path):
    (tmp_path / "thingplug.py").write_text(PLUGIN_SRC)
    dist = tmp_path / "thingplug-1.2.3.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: thingplug\nVersion: 1.2.3\n")
    (dist / "entry_points.txt").write_text("[hoconv]\nthing = thingplug\n")
    env = dict(os.environ, PYTHONPATH=str(tmp_path))
    out = subprocess.run([sys.executable, "-m", "hoconv", "plugins"], env=env, capture_output=True, text=True, check=True)
    line = [l for l in out.stdout.splitlines() if l.startswith("thing ")]
    assert line and "1.2.3" in line[0] and "hoconv_read_asset" in line[0]
