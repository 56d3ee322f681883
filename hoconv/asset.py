"""Format-neutral view of an asset. Readers return subclasses; the core never parses files."""
from __future__ import annotations

import abc
import os
import tempfile
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class FormatInfo:
    """A file format a plugin handles."""

    name: str
    extensions: tuple[str, ...]
    can_read: bool
    can_write: bool
    description: str = ""
    #: the in-memory asset kind its reader returns and its writer takes (default: ``name``); the
    #: FBX plugin reads and writes glTF assets, through Blender
    asset_format: str | None = None

    @property
    def kind(self) -> str:
        return self.asset_format or self.name


class Asset(abc.ABC):
    """A document as read, kept losslessly, plus the queries synthesis needs.

    Only readers, writers and :meth:`with_hand` (the final "attach hand track" step) change it;
    :meth:`with_hand` returns a new asset and leaves this one as it was.
    """

    #: format name, e.g. "gltf"
    format: str = ""
    #: the file it was read from (None for a new asset)
    path: Path | None = None

    @property
    def kind(self) -> str:
        """The in-memory kind (``"gltf"``, ``"usd"``) writers and converters dispatch on; the
        same as :attr:`format` except for formats read through another one's model (FBX)."""
        return self.format

    @abc.abstractmethod
    def summary(self) -> dict:
        """JSON-ready description for ``hoconv inspect``: nodes, animations (with durations),
        skins, meshes and the hoconv tags found."""

    @abc.abstractmethod
    def node_names(self) -> list[str]:
        """Names of all nodes (prims) in document order; unnamed ones as ``"#<index>"``."""

    @abc.abstractmethod
    def tagged_objects(self) -> list[tuple[str, dict]]:
        """``[(node_name, tag)]`` for every node whose extras (USD: customData) ``hoconv`` dict
        names an ``object`` (DESIGN.md section 5)."""

    @abc.abstractmethod
    def animation_names(self) -> list[str]:
        """Names of the animations (unnamed as ``"#<index>"``)."""

    @abc.abstractmethod
    def time_range(self, animation: str | None = None) -> tuple[float, float]:
        """(start, end) seconds of one animation or of all animations."""

    @abc.abstractmethod
    def sample_world(self, nodes: list[str], times, animation: str | None = None) -> np.ndarray:
        """(N, T, 4, 4) world transforms of ``nodes`` at ``times`` (seconds)."""

    # -- structure: what synthesis reads besides sample_world ------------------------------------
    # Nodes are addressed by name (or "#<index>") or by their index into node_names(). Readers
    # override these; the defaults say which format lacks them, as a one-line InputError.
    def _unsupported(self, what: str):
        from hoconv.errors import InputError
        raise InputError(f"{self.format or type(self).__name__} assets do not provide {what}", self.path)

    def node_index(self, name) -> int:
        """Index into :meth:`node_names` of ``name`` (a name or ``#<index>``; an int passes
        through); InputError if it is missing or ambiguous."""
        self._unsupported("node lookup")

    def node_parents(self) -> np.ndarray:
        """(N,) index of each node's parent in :meth:`node_names`, -1 for roots."""
        self._unsupported("the node hierarchy")

    def subtree(self, name) -> list[int]:
        """Indices of the node and all its descendants, the node first, then in document order."""
        root = self.node_index(name)
        par = self.node_parents()
        inside = np.zeros(len(par), bool)
        inside[root] = True
        changed = True
        while changed:  # propagate membership down the hierarchy (depth iterations)
            new = inside | ((par >= 0) & inside[np.maximum(par, 0)])
            changed = bool((new != inside).any())
            inside = new
        return [root] + [int(i) for i in np.flatnonzero(inside) if i != root]

    def rest_local(self, name) -> np.ndarray:
        """(4, 4) the node's rest (un-animated) transform relative to its parent, in metres, +Y up."""
        self._unsupported("rest transforms")

    def mesh_triangles(self, name) -> tuple[np.ndarray, np.ndarray] | None:
        """((V, 3) float64, (F, 3) int64) triangles of the node's own mesh (every triangle
        primitive merged) in the node's frame, metres, +Y up; None if the node has no mesh."""
        self._unsupported("meshes")

    def check_keys(self) -> None:
        """InputError naming the animation if any key time or value is NaN or infinite."""

    @abc.abstractmethod
    def with_hand(self, rig, motion, *, animation: str | None = None, extras: dict | None = None) -> "Asset":
        """A copy with the skinned hand of ``rig`` animated by ``motion`` (a HandMotion) added:
        joint nodes, one skinned mesh node, a skin, channels in ``animation`` (an existing one by
        name, or a new one with that name), and ``extras`` merged into the asset's hoconv record."""


@contextmanager
def atomic_output(path: os.PathLike | str, suffix: str | None = None):
    """Yield a temporary path next to ``path``; on success rename it over ``path``.

    On any exception the temporary file is removed and ``path`` is left as it was.
    """
    path = Path(path)
    parent = path.parent if str(path.parent) else Path(".")
    fd, tmp = tempfile.mkstemp(dir=parent, prefix=f".{path.name}.", suffix=suffix or path.suffix)
    os.close(fd)
    tmp = Path(tmp)
    try:
        yield tmp
        os.chmod(tmp, 0o644 & ~_umask())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def _umask() -> int:
    m = os.umask(0)
    os.umask(m)
    return m
