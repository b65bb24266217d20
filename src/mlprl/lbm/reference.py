"""Plain NumPy implementation of one LBM step: the test oracle and the ``device="numpy"`` back end.

Streaming is ``np.roll`` per population (pull: ``f_i(x) <- f*_i(x - c_i)``, periodic by
construction); links whose source is solid or lies outside a non-periodic face are then replaced
by the boundary rules, evaluated on index arrays of the NEAR nodes; the collision acts on whole
arrays. Same rules and formulas as :mod:`mlprl.lbm.kernels_cpu` (see there and
:mod:`mlprl.lbm.cell`); arrays use the solver's 3-D view ``(B, q, nx, ny, nz)``.
"""

from __future__ import annotations

import numpy as np

from .codes import (
    BGK,
    NEAR,
    OUTFLOW,
    P_CS2,
    P_D3,
    P_HALF,
    P_OMEGA,
    P_OMEGA_MINUS,
    P_SMAG,
    P_TAU,
    PERIODIC,
    PRESSURE,
    SOLID,
    TRT,
    VELOCITY,
    WALL,
)


def _fix_links(fo, streamed, ntype, usolid, face_kind, face_u, face_rho, c, w, opp):
    """Overwrite the non-plain links of NEAR nodes in ``streamed`` (shape (B, q, nx, ny, nz))."""
    nb, q, nx, ny, nz = fo.shape
    b, x, y, z = np.nonzero(ntype == NEAR)
    if b.size == 0:
        return
    dtype = fo.dtype
    sizes = (nx, ny, nz)
    own = fo[b, :, x, y, z]  # (M, q)
    rho = own.sum(axis=1)
    u = (own @ c.astype(dtype)) / rho[:, None]
    usq = (u * u).sum(axis=1)
    node = (x, y, z)
    for i in range(q):
        src = [node[a] - c[i, a] for a in range(3)]
        best = np.full(b.size, 99, dtype=np.int64)
        bface = np.full(b.size, -1, dtype=np.int64)
        for a in range(3):
            periodic = face_kind[2 * a] == PERIODIC
            for side, out in ((0, src[a] < 0), (1, src[a] >= sizes[a])):
                if periodic:
                    src[a] = np.where(out, src[a] + (sizes[a] if side == 0 else -sizes[a]), src[a])
                else:
                    kind = face_kind[2 * a + side]
                    take = out & (kind < best)
                    best = np.where(take, kind, best)
                    bface = np.where(take, 2 * a + side, bface)
        value = streamed[b, i, x, y, z].copy()
        f_opp = fo[b, opp[i], x, y, z]
        out_any = bface >= 0
        # walls and velocity faces: moving bounce-back with the velocity of the faces crossed
        # (a corner link sums the velocities of its wall/velocity faces)
        sel = out_any & ((best == WALL) | (best == VELOCITY))
        if sel.any():
            cuw = np.zeros(int(sel.sum()), dtype=dtype)
            for face in range(6):
                axis, side = face // 2, face % 2
                if face_kind[face] not in (WALL, VELOCITY) or face_kind[2 * axis] == PERIODIC:
                    continue
                crossed = (node[axis][sel] - c[i, axis] < 0) if side == 0 else (
                    node[axis][sel] - c[i, axis] >= sizes[axis])
                if not crossed.any():
                    continue
                others = [node[k][sel][crossed] for k in range(3) if k != axis]
                uw = face_u[face][:, others[0], others[1]]
                cuw[crossed] += (c[i][:, None].astype(dtype) * uw).sum(axis=0)
            value[sel] = f_opp[sel] + dtype.type(6.0) * dtype.type(w[i]) * rho[sel] * cuw
        for face in range(6):
            sel_p = out_any & (bface == face) & (best == PRESSURE)
            if sel_p.any():
                cu = u[sel_p] @ c[i].astype(dtype)
                value[sel_p] = -f_opp[sel_p] + dtype.type(2.0 * w[i]) * face_rho[face] * (
                    1 + dtype.type(4.5) * cu * cu - dtype.type(1.5) * usq[sel_p])
        handled = out_any & (best != OUTFLOW)
        # outflow (clamp) and in-domain links
        rest = ~handled
        sx = np.clip(src[0][rest], 0, nx - 1)
        sy = np.clip(src[1][rest], 0, ny - 1)
        sz = np.clip(src[2][rest], 0, nz - 1)
        br = b[rest]
        solid = ntype[br, sx, sy, sz] == SOLID
        plain = fo[br, i, sx, sy, sz]
        cuw = (usolid[br, :, sx, sy, sz] @ c[i].astype(dtype)).astype(dtype)
        bounced = f_opp[rest] + dtype.type(6.0) * dtype.type(w[i]) * rho[rest] * cuw
        value[rest] = np.where(solid, bounced, plain)
        streamed[b, i, x, y, z] = value


def equilibrium(rho, u, c, w):
    """feq for rho (B, *s) and u (B, 3, *s), c (q, 3): returns (B, q, *s) in rho's dtype."""
    dtype = rho.dtype
    cu = np.einsum("qa,ba...->bq...", c.astype(dtype), u)
    usq = (u * u).sum(axis=1)[:, None]
    wq = w.astype(dtype).reshape((1, -1) + (1,) * (rho.ndim - 1))
    return wq * rho[:, None] * (1 + 3 * cu + dtype.type(4.5) * cu * cu - dtype.type(1.5) * usq)


def step(fo, ntype, usolid, face_kind, face_u, face_rho, force, c, w, opp, model, prm):
    """Return ``f_new`` after one pull stream-collide step of ``fo`` (B, q, nx, ny, nz)."""
    q = fo.shape[1]
    dtype = fo.dtype
    streamed = np.empty_like(fo)
    for i in range(q):
        streamed[:, i] = np.roll(fo[:, i], shift=tuple(int(v) for v in c[i]), axis=(1, 2, 3))
    _fix_links(fo, streamed, ntype, usolid, face_kind, face_u, face_rho, c, w, opp)
    cfl = c.astype(dtype)
    half = prm[P_HALF]
    rho = streamed.sum(axis=1)
    mom = np.einsum("qa,bq...->ba...", cfl, streamed)
    if force is not None:
        mom = mom + half * force
    u = mom / rho[:, None]
    feq = equilibrium(rho, u, c, w)
    wq = w.astype(dtype).reshape((1, -1) + (1,) * 3)
    cu = np.einsum("qa,ba...->bq...", cfl, u)
    if force is not None:
        cf = np.einsum("qa,ba...->bq...", cfl, force)
        uf = (u * force).sum(axis=1)[:, None]
        sym = wq * (9 * cu * cf - 3 * uf)
        anti = wq * 3 * cf
    if model == BGK:
        omega = prm[P_OMEGA]
        out = streamed + omega * (feq - streamed)
        if force is not None:
            out = out + (1 - half * omega) * (sym + anti)
    elif model == TRT:
        omp, omm = prm[P_OMEGA], prm[P_OMEGA_MINUS]
        rev = streamed[:, opp]
        feq_rev = feq[:, opp]
        out = (streamed - omp * half * (streamed + rev - feq - feq_rev)
               - omm * half * (streamed - rev - feq + feq_rev))
        if force is not None:
            out = out + (1 - half * omp) * sym + (1 - half * omm) * anti
    else:
        cs2 = prm[P_CS2]
        neq = streamed - feq
        pi = np.einsum("qa,qc,nq...->nac...", cfl, cfl, neq)
        if prm[P_D3] == 0:  # 2-D grids: the viewed y axis is not a dimension
            pi[:, 1, :] = 0
            pi[:, :, 1] = 0
        norm = np.sqrt((pi * pi).sum(axis=(1, 2)))
        tau0 = prm[P_TAU]
        tau_eff = half * (tau0 + np.sqrt(tau0 * tau0 + prm[P_SMAG] * norm / rho))
        om = (1 / tau_eff).astype(dtype)
        qab = np.einsum("qa,qc->qac", cfl, cfl) - cs2 * np.eye(3, dtype=dtype)
        f1 = wq * dtype.type(4.5) * np.einsum("qac,nac...->nq...", qab, pi)
        out = feq + (1 - om[:, None]) * f1
        if force is not None:
            out = out + (1 - half * om[:, None]) * sym + half * anti
    out = out.astype(dtype, copy=False)
    solid = ntype == SOLID
    if solid.any():
        out = np.where(solid[:, None], fo, out)
    return out
