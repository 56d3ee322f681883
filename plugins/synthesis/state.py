"""The synthesis state the passes hand on: frozen, each pass returns a new one (``replace``).

* ``keys``: hand key frames ``Key(time, kind, pose (26,), info)``, kind ``contact`` |
  ``transition_start`` | ``transition_end`` | ``state`` (a pose held in a state without
  transitions);
* ``segments``: observed hand transitions placed and stretched in the animation
  ``Segment(start, end, times (M,), poses (M, 26), theta1 (26,), transition)``;
* ``poses (T, 26)``: the dense hand track at the object track's times (NaN = not filled yet);
* ``space``: ``"demonstrator"`` until the retarget pass, then ``"rig"`` (``hand`` is the HandRig
  the poses are expressed for); ``ref (3, 3)`` the reference rotation of the wrist rotation vectors.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace  # noqa: F401  (replace re-exported)

import numpy as np


@dataclass(frozen=True)
class Key:
    time: float
    kind: str
    pose: np.ndarray
    info: dict = field(default_factory=dict)


@dataclass(frozen=True)
class Segment:
    start: float
    end: float
    times: np.ndarray
    poses: np.ndarray
    theta1: np.ndarray
    transition: dict = field(default_factory=dict)


@dataclass(frozen=True)
class SynthState:
    track: object
    package: object
    rig: object                 # the output rig (HandRig)
    demonstrator: object        # the demonstrator's skeleton (HandRig, no skin)
    hand: object                # the HandRig the poses are currently expressed for
    ref: np.ndarray
    options: dict
    space: str = "demonstrator"
    keys: tuple = ()
    segments: tuple = ()
    poses: np.ndarray | None = None
    warnings: tuple = ()
    log: dict = field(default_factory=dict)

    @property
    def times(self) -> np.ndarray:
        return self.track.times
