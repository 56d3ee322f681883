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


class Asset(abc.ABC):
    """A document as read, kept losslessly, plus the queries synthesis needs.

    Only readers, writers and :meth:`with_hand` (the final "attach hand track" step) change it;
    :meth:`with_hand` returns a new asset and leaves this one as it was.
    """

    #: format name, e.g. "gltf"
    format: str = ""
    #: the file it was read from (None for a new asset)
    path: Path | None = None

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
