"""The plugin manager: built-in plugins first, then the ``hoconv`` entry-point group."""
from __future__ import annotations

import importlib
from functools import lru_cache

import pluggy

from . import hookspecs

hookimpl = pluggy.HookimplMarker("hoconv")

#: built-in plugins, registered under these names exactly as their entry points name them
DEFAULT_PLUGINS: tuple[tuple[str, str], ...] = (
    ("gltf", "hoconv_plugins.gltf"),
    ("usd", "hoconv_plugins.usd"),
    ("rigs", "hoconv_plugins.rigs"),
    ("preview", "hoconv_plugins.preview"),
    ("structured_light", "hoconv_plugins.structured_light"),
    ("synthesis", "hoconv_plugins.synthesis"),
    ("fbx_blender", "hoconv_plugins.fbx_blender"),
    ("capture_ingest", "hoconv_plugins.capture_ingest"),  # issue 4: train / evaluate-training
)


def make_plugin_manager(load_entrypoints: bool = True) -> pluggy.PluginManager:
    """A fresh plugin manager with the built-ins and (optionally) every installed plugin."""
    pm = pluggy.PluginManager("hoconv")
    pm.add_hookspecs(hookspecs)
    for name, module in DEFAULT_PLUGINS:
        pm.register(importlib.import_module(module), name=name)
    if load_entrypoints:
        pm.load_setuptools_entrypoints("hoconv")
    return pm


@lru_cache(maxsize=1)
def _cached() -> pluggy.PluginManager:
    return make_plugin_manager()


_override: list[pluggy.PluginManager] = []


def get_plugin_manager() -> pluggy.PluginManager:
    """The process-wide plugin manager (built once; tests may swap it with :func:`use`)."""
    return _override[-1] if _override else _cached()


class use:
    """Context manager: make ``pm`` the process-wide plugin manager for a while (tests)."""

    def __init__(self, pm: pluggy.PluginManager):
        self.pm = pm

    def __enter__(self):
        _override.append(self.pm)
        return self.pm

    def __exit__(self, *exc):
        _override.remove(self.pm)


def describe_plugins(pm: pluggy.PluginManager | None = None) -> list[dict]:
    """One dict per registered plugin: name, version, module, hooks (sorted)."""
    pm = pm or get_plugin_manager()
    dists = {id(p): d for p, d in pm.list_plugin_distinfo()}
    out = []
    for name, plugin in sorted(pm.list_name_plugin(), key=lambda x: x[0]):
        if plugin is None:
            continue
        dist = dists.get(id(plugin))
        if dist is not None:
            version = dist.version
            project = dist.metadata["name"]
        else:
            version = getattr(plugin, "__version__", None) or _core_version()
            project = "hoconv" if getattr(plugin, "__name__", "").startswith("hoconv") else None
        hooks = sorted(h.name for h in pm.get_hookcallers(plugin) or [])
        out.append({"name": name, "version": version, "distribution": project,
                    "module": getattr(plugin, "__name__", type(plugin).__name__), "hooks": hooks})
    return out


def _core_version() -> str:
    from . import __version__
    return __version__
