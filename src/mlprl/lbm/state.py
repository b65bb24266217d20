"""Saving and restoring a solver: everything needed to resume a run.

The state is a plain dict of NumPy arrays and integers (populations, node types, solid
velocities, face conditions, force, imposed velocity, counters) in the internal 3-D view, so it
pickles and goes into checkpoints as it is. Its keys and layout are a stable format: saved states
and checkpoints of earlier runs load unchanged.
"""

from __future__ import annotations


class StateIO:
    """``state_dict`` / ``load_state_dict`` of :class:`mlprl.lbm.solver.LBM` (a mixin of it)."""

    def state_dict(self) -> dict:
        """Everything needed to resume: populations, solid state, faces, force, counters."""
        if self._backend is not None:
            self._backend.download_f(self._f)
        return {
            "f": self._f.copy(),
            "ntype": self._ntype.copy(),
            "usolid": self._usolid.copy(),
            "face_kind": self._face_kind.copy(),
            "face_u": [a.copy() for a in self._fu],
            "face_rho": self._face_rho.copy(),
            "force": None if self._force3 is None else self._force3.copy(),
            "impose": None if self._impose is None else tuple(a.copy() for a in self._impose),
            "time_step": self.time_step,
            "node_updates": self.node_updates,
        }

    def load_state_dict(self, state: dict) -> None:
        """Restore a :meth:`state_dict` taken from a solver of the same lattice, shape and batch."""
        if state["f"].shape != self._f.shape:
            raise ValueError(f"state f has shape {state['f'].shape}, expected {self._f.shape}")
        self._f[:] = state["f"]
        self._g[:] = state["f"]
        self._has_prev = False
        self._ntype[:] = state["ntype"]
        self._usolid[:] = state["usolid"]
        self._face_kind[:] = state["face_kind"]
        for a, b in zip(self._fu, state["face_u"], strict=True):
            a[:] = b
        self._face_rho[:] = state["face_rho"]
        self._force3 = None if state["force"] is None else state["force"].astype(self.dtype)
        self._impose = None if state["impose"] is None else tuple(a.copy() for a in state["impose"])
        self.time_step = int(state["time_step"])
        self.node_updates = int(state["node_updates"])
        self._flags_dirty = True
        if self._backend is not None:
            self._backend.upload_f(self._f)
            self._backend.faces_changed()
            self._backend.force_changed()
            self._backend.impose_changed()
