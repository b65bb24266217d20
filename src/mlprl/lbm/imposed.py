"""Imposed interior velocity: masked fluid nodes reset to an equilibrium after every step.

The condition is stored as a compact node list per batch member, ``(nodes, u, rho)`` with
``nodes`` the flat node indices (padded with -1), ``u`` ``(B, 3, m)`` and ``rho`` ``(B, m)``
(NaN: keep the node's own density); :func:`mlprl.lbm.kernels_cpu.impose_equilibrium` applies it.
"""

from __future__ import annotations

import numpy as np

from .codes import SOLID


class ImposedVelocity:
    """The interior velocity condition of :class:`mlprl.lbm.solver.LBM` (a mixin of it).

    The node list lives in the solver's ``_impose`` (None: no condition).
    """

    def impose_velocity(self, mask, u_lu=None, rho=None) -> None:
        """Interior velocity condition: after every step, masked fluid nodes are set to
        ``feq(rho, u_lu)`` with ``rho`` their own density (None) or the given value(s).

        Args:
            mask: bool ``(*shape)`` (or ``(batch, *shape)``), or None to clear the condition.
            u_lu: ``(d,)``, ``(batch, d)``, ``(d, *shape)`` or ``(batch, d, *shape)``.
            rho: None, a scalar, or a field like ``mask``.
        """
        if mask is None:
            self._impose = None
            if self._backend is not None:
                self._backend.impose_changed()
            return
        if u_lu is None:
            raise ValueError("u_lu is required when mask is given")
        layout = self._layout
        m3 = layout.mask_to_view(mask, "mask")
        u3 = layout.vec_to_view(u_lu, "u_lu")
        r3 = (np.full((self._nb,) + self._view, np.nan, dtype=self.dtype) if rho is None
              else layout.scalar_field(rho, "rho"))
        if rho is not None and (np.any(~np.isfinite(r3)) or np.any(r3 <= 0)):
            raise ValueError("rho must be finite and > 0")
        flat_m = m3.reshape(self._nb, -1) & (self._ntype.reshape(self._nb, -1) != SOLID)
        counts = flat_m.sum(axis=1)
        mmax = int(counts.max()) if counts.size else 0
        nodes = np.full((self._nb, mmax), -1, dtype=np.int64)
        uu = np.zeros((self._nb, 3, mmax), dtype=self.dtype)
        rr = np.zeros((self._nb, mmax), dtype=self.dtype)
        u_flat = u3.reshape(self._nb, 3, -1)
        r_flat = r3.reshape(self._nb, -1)
        for b in range(self._nb):
            idx = np.flatnonzero(flat_m[b])
            nodes[b, : idx.size] = idx
            uu[b, :, : idx.size] = u_flat[b][:, idx]
            rr[b, : idx.size] = r_flat[b, idx]
        self._impose = (nodes, uu, rr)
        if self._backend is not None:
            self._backend.impose_changed()
