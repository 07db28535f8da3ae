"""k of the last m frames: when an object starts, and stops, counting as in view.

A detector's single frame can be wrong both ways: a misread in clutter, a frame lost to motion
blur. An object counts as in view once ``k`` of the last ``m`` frames showed it, and stops only
once ``k`` of the last ``m`` frames did not: so a lone false positive claims nothing, and a few
lost frames do not make a holder lose its object (Δ_i neither switches on nor drops on one frame).
"""

from __future__ import annotations

from collections import deque


class Debounce:
    def __init__(self, k: int, m: int) -> None:
        if not 1 <= k <= m:
            raise ValueError(f"debounce needs 1 ≤ k ≤ m, got k = {k}, m = {m}")
        self.k, self.m = k, m
        self._frames: dict[str, deque[bool]] = {}
        self.on: set[str] = set()

    def frame(self, seen: set[str]) -> set[str]:
        """One more frame, in which ``seen`` were found: the objects in view now."""
        for obj in seen - self._frames.keys():
            self._frames[obj] = deque(maxlen=self.m)
        for obj, window in list(self._frames.items()):
            window.append(obj in seen)
            hits = sum(window)
            if obj not in self.on and hits >= self.k:
                self.on.add(obj)
            elif obj in self.on and len(window) - hits >= self.k:
                self.on.discard(obj)
            if obj not in self.on and hits == 0:
                del self._frames[obj]  # nothing left to remember: an object out of view for m frames
        return set(self.on)
