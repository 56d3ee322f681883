"""hoconv hook specifications, grouped by phase.

A plugin is any module or object with functions named like these hooks, decorated with
``hoconv.hookimpl``. Built-in plugins (``hoconv_plugins.*``) are registered through the same
``hoconv`` entry-point group as third-party ones::

    # pyproject.toml of a third-party plugin
    [project.entry-points.hoconv]
    myplugin = "my_package.hoconv_plugin"

Each docstring is the hook's contract: what it gets, what it returns, and how it is called
("first result": the first non-None answer wins, later plugins are not asked; "all": every
plugin's answer is collected into a list).
"""
from __future__ import annotations

import pluggy

hookspec = pluggy.HookspecMarker("hoconv")


# ---------------------------------------------------------------------------------------------
# Asset I/O
# ---------------------------------------------------------------------------------------------
@hookspec
def hoconv_asset_formats():
    """Describe the file formats this plugin reads or writes. Called: all.

    Return a list of :class:`hoconv.asset.FormatInfo` (name, extensions, can_read, can_write).
    Used for ``hoconv plugins`` and for "unsupported file type" messages.
    """


@hookspec(firstresult=True)
def hoconv_read_asset(path, options):
    """Read the asset at ``path`` (a :class:`pathlib.Path`). Called: first result.

    Return a :class:`hoconv.asset.Asset`, or None if this plugin does not handle the file type
    (decide by extension or magic, cheaply). Raise :class:`hoconv.errors.InputError` with a
    one-line message naming the problem if the file is this plugin's type but malformed.
    ``options`` is a dict of reader options (may be empty).
    """


@hookspec(firstresult=True)
def hoconv_write_asset(asset, path, options):
    """Write ``asset`` to ``path``. Called: first result.

    ``path`` is a temporary file in the output directory with the final file's extension; the
    core renames it over the final name only after the hook returns, and deletes it if the hook
    raises. Return True if written, None if this plugin does not write that extension or that kind
    of asset. Must be deterministic: the same asset and options give the same bytes.
    """


@hookspec(firstresult=True)
def hoconv_convert_asset(asset, format, options):
    """Re-express ``asset`` as an in-memory asset of kind ``format`` (``"gltf"``, ``"usd"``: the
    :attr:`hoconv.asset.FormatInfo.asset_format` a writer takes). Called: first result.

    Used when the output's format differs from the input's (``hoconv in.usda out.glb``): the core
    converts before attaching the hand, so the hand is written natively (a glTF skin, UsdSkel).
    Return ``(new_asset, warnings)`` -- the same scene, node names, transforms, animation (in
    metres, +Y up, seconds) and hoconv tags; ``warnings`` a list of one-line strings naming what the
    target cannot hold -- or None if this plugin does not convert between these kinds.
    """


@hookspec(firstresult=True)
def hoconv_new_asset(format, options):
    """Create an empty asset of ``format`` (e.g. ``"gltf"``). Called: first result.

    Used by commands that make a file from scratch (``hoconv rig rom``). Return an Asset or None.
    """


# ---------------------------------------------------------------------------------------------
# Hand rigs
# ---------------------------------------------------------------------------------------------
@hookspec
def hoconv_register_rigs():
    """Offer hand rigs. Called: all.

    Return a list of :class:`hoconv.rig.RigEntry` (name, side, file, description, loader). Names
    must be unique across plugins; ``hoconv rigs`` lists them and ``--rig NAME`` picks one.
    """


@hookspec
def hoconv_register_joint_maps():
    """Offer joint-name maps for loading a user's own skinned hand. Called: all.

    Return a dict ``{map_name: path_to_json}``; each JSON maps the 26 OpenXR joint names
    (``hoconv.hand.JOINTS``) to the node names of some naming scheme.
    """


# ---------------------------------------------------------------------------------------------
# Object packages
# ---------------------------------------------------------------------------------------------
@hookspec(firstresult=True)
def hoconv_find_package(object_id, options):
    """Locate the trained package of ``object_id`` after the built-in lookup failed.
    Called: first result. Return a path to a ``.hopkg`` file or None.
    """


# ---------------------------------------------------------------------------------------------
# Synthesis
# ---------------------------------------------------------------------------------------------
@hookspec
def hoconv_register_passes():
    """Offer synthesis passes. Called: all.

    Return a list of pass factories: callables ``factory(**options) -> pass_fn`` with a ``name``
    attribute. A factory with the name of an existing pass replaces it; a new name is added and
    can be placed with ``--passes`` (``hoconv IN OUT --passes keyposes,retarget,mine,...``).
    Optional factory attributes: ``after = "<pass name>"`` runs it right after that pass in the
    default order; ``auto = True`` appends it to the default order; ``defaults`` documents its
    options. The factory receives every convert option (take the ones you know, ignore the rest).

    ``pass_fn(state) -> state`` gets and returns a frozen
    :class:`hoconv_plugins.synthesis.state.SynthState` (use ``dataclasses.replace``): the object
    track, the package, the output rig, key frames, observed-transition segments and, after
    ``interpolate``, the dense hand poses ``(T, 26)`` (wrist translation + rotation vector in the
    object's frame, then the 20 finger angles; ``state.space`` says whether they are in the
    demonstrator's anatomy or the rig's). The built-ins are ``keyposes``, ``retarget``,
    ``interpolate``, ``blend`` (default order).
    """


# ---------------------------------------------------------------------------------------------
# Training
# ---------------------------------------------------------------------------------------------
@hookspec
def hoconv_register_capture_sources():
    """Offer capture sources (e.g. the structured-light simulator). Called: all.

    Return a list of objects with ``name`` and ``record(object_id, demo, out_dir, **options)``.
    """


@hookspec
def hoconv_register_ingestors():
    """Offer capture ingestors that train object packages. Called: all.

    Return a list of objects with ``name`` and ``train(capture_dir, out_file, **options)``.
    """


# ---------------------------------------------------------------------------------------------
# Output helpers
# ---------------------------------------------------------------------------------------------
@hookspec(firstresult=True)
def hoconv_render_preview(asset, out_path, options):
    """Render a contact sheet of the animated ``asset`` to the PNG ``out_path`` (a temporary
    file, renamed by the core). ``options``: ``frames`` (int), ``size`` ((w, h) of one frame).
    Called: first result. Return True if rendered, None if this plugin cannot render the asset.
    """
