"""Body force: the force density field that the step kernels apply to every fluid node.

The kernels add it with Guo forcing (Guo, Zheng & Shi 2002, Phys. Rev. E 65, 046308; the per-cell
formulas are in :mod:`mlprl.lbm.cell`); :meth:`mlprl.lbm.solver.LBM.macroscopic` reports the
Guo-forced velocity. This module only stores and validates the field.
"""

from __future__ import annotations

import numpy as np

from .layout import pack_vectors


class BodyForce:
    """The ``force`` property of :class:`mlprl.lbm.solver.LBM` (a mixin of it).

    The field lives in the solver's ``_force3`` ``(B, 3, *view)`` (None: no force).
    """

    @property
    def force(self):
        """Body-force density ``(d, *shape)`` (or batch) in lattice units, Guo forcing; None = off.

        Assign a new array to change it. The solver keeps the field in its internal buffer
        (reused while the shape stays the same, so a per-step update allocates nothing); reading
        the property returns a fresh copy in the user layout.
        """
        if self._force3 is None:
            return None
        f3 = self._force3[:, [0, 2]] if self.lattice.d == 2 else self._force3
        return self._layout.user(np.ascontiguousarray(f3), 1).copy()

    @force.setter
    def force(self, value) -> None:
        if value is None:
            self._force3 = None
        else:
            d = self.lattice.d
            v = np.asarray(value)
            if v.shape == (d,):
                v = np.broadcast_to(v.reshape((d,) + (1,) * d), (d,) + self.shape)
            if v.shape == (d,) + self.shape:
                v = np.broadcast_to(v[None], (self._nb, d) + self.shape)
            elif not (self.batch is not None and v.shape == (self._nb, d) + self.shape):
                raise ValueError(f"force must have shape ({d}, *{self.shape}), got {v.shape}")
            if not np.all(np.isfinite(v)):
                raise ValueError("force must be finite")
            f3 = self._force3
            if f3 is None or f3.shape != (self._nb, 3) + self._view:
                f3 = np.zeros((self._nb, 3) + self._view, dtype=self.dtype)
            pack_vectors(f3, v, d)
            self._force3 = f3
        if self._backend is not None:
            self._backend.force_changed()
