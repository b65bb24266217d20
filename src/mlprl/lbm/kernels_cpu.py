"""Numba CPU helpers of the fused kernels: boundary link rules, guard, moments, bodies.

Layout: populations ``f[b, i, x, y, z]`` (batch, population, 3-D view; 2-D grids are viewed as
``(nx, 1, ny)``), the last axis contiguous. The fused step itself is generated per lattice and
collision (:mod:`mlprl.lbm.codegen` -> :mod:`mlprl.lbm.kernels_generated`); for every row
``(b, x, y)`` in parallel (``prange`` over chunks of rows) it

1. pulls and collides the row, ``f_new[i, x, y, z] = C(f_old[i, x - c_i])``, in one loop over
   ``z`` that LLVM vectorises (source rows wrap on periodic axes, are clamped otherwise; at the
   row ends ``z`` wraps, which is exact for FLUID nodes);
2. in rows holding a node the vector path does not update exactly (row flags ``ROW_ENDS`` /
   ``ROW_INNER`` with the span of the inner ones, from :func:`refresh_flags`; inner NEAR nodes
   that only cross outflow faces across x or y are exact, :func:`_row_path_exact`), redoes those
   nodes in a serial pass per chunk of rows, after the chunk's store fence (so every row
   streams): the boundary gather generated inline and unrolled per link
   (:func:`mlprl.lbm.codegen._fix_lines`: the rules of :func:`fix_node`, links whose source is
   solid or outside a non-periodic face get the boundary rule of :mod:`mlprl.lbm.cell`), then the
   same cell function (3-D lattices: the row's gathered nodes together, through the vectorised
   row function). :func:`gather_node` and :func:`fix_node` are the per-node form of the same
   rules, the CUDA kernels' node function;
3. leaves solid nodes' populations unchanged (they are never read by fluid nodes).

The same link rules are written, vectorised, in :mod:`mlprl.lbm.reference` (the test oracle) and,
per thread, in :mod:`mlprl.lbm.kernels_cuda`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .cell import anti_bounce_back, feq_scalar, moving_bounce_back
from .codes import (
    FLUID,
    NEAR,
    OUTFLOW,
    P_K3,
    P_K6,
    P_K15,
    P_K45,
    P_ONE,
    P_TWO,
    PERIODIC,
    PRESSURE,
    ROW_ENDS,
    ROW_INNER,
    SOLID,
    UNCOVERED,
    VELOCITY,
    WALL,
)

_OPTS = dict(cache=True, fastmath=True, nogil=True, error_model="numpy")


@njit(inline="always", cache=True, error_model="numpy")
def _wall_velocity_dot(face, fu_x, fu_y, fu_z, x, y, z, cx, cy, cz):
    if face < 2:
        return cx * fu_x[face, 0, y, z] + cy * fu_x[face, 1, y, z] + cz * fu_x[face, 2, y, z]
    if face < 4:
        f = face - 2
        return cx * fu_y[f, 0, x, z] + cy * fu_y[f, 1, x, z] + cz * fu_y[f, 2, x, z]
    f = face - 4
    return cx * fu_z[f, 0, x, y] + cy * fu_z[f, 1, x, y] + cz * fu_z[f, 2, x, y]


@njit(**_OPTS)
def fix_node(fo, tmp, zcol, b, x, y, z, ntype, usolid, face_kind, fu_x, fu_y, fu_z, face_rho,
              ci, cf, w, opp, prm):
    """Apply the boundary rule to every link of node (b, x, y, z) whose source is not fluid."""
    q = ci.shape[0]
    nx = fo.shape[2]
    ny = fo.shape[3]
    nz = fo.shape[4]
    k6 = prm[P_K6]
    one = prm[P_ONE]
    k45 = prm[P_K45]
    k15 = prm[P_K15]
    two = prm[P_TWO]
    rho = fo[b, 0, x, y, z] * 0
    mx = rho
    my = rho
    mz = rho
    for i in range(q):
        v = fo[b, i, x, y, z]
        rho += v
        mx += cf[i, 0] * v
        my += cf[i, 1] * v
        mz += cf[i, 2] * v
    ux = mx / rho
    uy = my / rho
    uz = mz / rho
    usq = ux * ux + uy * uy + uz * uz
    px = face_kind[0] == PERIODIC
    py = face_kind[2] == PERIODIC
    pz = face_kind[4] == PERIODIC
    for i in range(q):
        sx = x - ci[i, 0]
        sy = y - ci[i, 1]
        sz = z - ci[i, 2]
        best = 99
        bface = -1
        fa = -1
        fb = -1
        fc = -1
        if sx < 0:
            if px:
                sx += nx
            else:
                fa = 0
        elif sx >= nx:
            if px:
                sx -= nx
            else:
                fa = 1
        if sy < 0:
            if py:
                sy += ny
            else:
                fb = 2
        elif sy >= ny:
            if py:
                sy -= ny
            else:
                fb = 3
        if sz < 0:
            if pz:
                sz += nz
            else:
                fc = 4
        elif sz >= nz:
            if pz:
                sz -= nz
            else:
                fc = 5
        if fa >= 0 and face_kind[fa] < best:
            best = face_kind[fa]
            bface = fa
        if fb >= 0 and face_kind[fb] < best:
            best = face_kind[fb]
            bface = fb
        if fc >= 0 and face_kind[fc] < best:
            best = face_kind[fc]
            bface = fc
        cx = cf[i, 0]
        cy = cf[i, 1]
        cz = cf[i, 2]
        if bface >= 0:
            if best == WALL or best == VELOCITY:
                # a corner link uses the sum of the velocities of the wall/velocity faces it
                # crosses, so that a moving lid keeps mass exactly at the corner nodes
                cuw = rho * 0
                if fa >= 0 and (face_kind[fa] == WALL or face_kind[fa] == VELOCITY):
                    cuw += _wall_velocity_dot(fa, fu_x, fu_y, fu_z, x, y, z, cx, cy, cz)
                if fb >= 0 and (face_kind[fb] == WALL or face_kind[fb] == VELOCITY):
                    cuw += _wall_velocity_dot(fb, fu_x, fu_y, fu_z, x, y, z, cx, cy, cz)
                if fc >= 0 and (face_kind[fc] == WALL or face_kind[fc] == VELOCITY):
                    cuw += _wall_velocity_dot(fc, fu_x, fu_y, fu_z, x, y, z, cx, cy, cz)
                tmp[i, zcol] = moving_bounce_back(fo[b, opp[i], x, y, z], w[i], rho, cuw, k6)
                continue
            if best == PRESSURE:
                cu = cx * ux + cy * uy + cz * uz
                tmp[i, zcol] = anti_bounce_back(fo[b, opp[i], x, y, z], w[i], face_rho[bface], cu,
                                                usq, one, k45, k15, two)
                continue
            # outflow: zero gradient, copy from the node clamped into the domain
            sx = min(max(sx, 0), nx - 1)
            sy = min(max(sy, 0), ny - 1)
            sz = min(max(sz, 0), nz - 1)
        if ntype[b, sx, sy, sz] == SOLID:
            cuw = (cx * usolid[b, 0, sx, sy, sz] + cy * usolid[b, 1, sx, sy, sz]
                   + cz * usolid[b, 2, sx, sy, sz])
            tmp[i, zcol] = moving_bounce_back(fo[b, opp[i], x, y, z], w[i], rho, cuw, k6)
        else:
            tmp[i, zcol] = fo[b, i, sx, sy, sz]


@njit(**_OPTS)
def gather_node(fo, tmp, b, x, y, z, ci, px, py, pz):
    """Plain pull gather of one node into ``tmp[:, 0]`` (periodic wrap, clamped otherwise)."""
    nx = fo.shape[2]
    ny = fo.shape[3]
    nz = fo.shape[4]
    for i in range(ci.shape[0]):
        sx = x - ci[i, 0]
        sy = y - ci[i, 1]
        sz = z - ci[i, 2]
        if sx < 0:
            sx = sx + nx if px else 0
        elif sx >= nx:
            sx = sx - nx if px else nx - 1
        if sy < 0:
            sy = sy + ny if py else 0
        elif sy >= ny:
            sy = sy - ny if py else ny - 1
        if sz < 0:
            sz = sz + nz if pz else 0
        elif sz >= nz:
            sz = sz - nz if pz else nz - 1
        tmp[i, 0] = fo[b, i, sx, sy, sz]


@njit(parallel=True, cache=True, nogil=True)
def density_guard(f, ntype):
    """Return (smallest fluid density, number of non-finite fluid densities).

    Compiled without fastmath: fastmath lets LLVM assume that no NaN exists and drop the test.
    """
    nb, q, nx, ny, nz = f.shape
    nrows = nb * nx
    mins = np.empty(nrows, dtype=np.float64)
    bad = np.zeros(nrows, dtype=np.int64)
    for r in prange(nrows):
        b = r // nx
        x = r % nx
        m = np.inf
        nbad = 0
        for y in range(ny):
            for z in range(nz):
                if ntype[b, x, y, z] == SOLID:
                    continue
                s = 0.0
                for i in range(q):
                    s += f[b, i, x, y, z]
                if not math.isfinite(s):
                    nbad += 1
                elif s < m:
                    m = s
        mins[r] = m
        bad[r] = nbad
    return mins.min(), bad.sum()


@njit(parallel=True, **_OPTS)
def macroscopic(f, ntype, usolid, force, has_force, cf, half, rho_out, u_out):
    """Density and velocity (Guo: ``u = (sum c f - F/2) / rho`` of post-collision ``f``).

    Solid nodes report the solid's velocity.
    """
    nb, q, nx, ny, nz = f.shape
    for r in prange(nb * nx):
        b = r // nx
        x = r % nx
        for y in range(ny):
            for z in range(nz):
                rho = f[b, 0, x, y, z] * 0
                mx = rho
                my = rho
                mz = rho
                for i in range(q):
                    v = f[b, i, x, y, z]
                    rho += v
                    mx += cf[i, 0] * v
                    my += cf[i, 1] * v
                    mz += cf[i, 2] * v
                if has_force:
                    mx -= half * force[b, 0, x, y, z]
                    my -= half * force[b, 1, x, y, z]
                    mz -= half * force[b, 2, x, y, z]
                rho_out[b, x, y, z] = rho
                if ntype[b, x, y, z] == SOLID:
                    for a in range(3):
                        u_out[b, a, x, y, z] = usolid[b, a, x, y, z]
                else:
                    u_out[b, 0, x, y, z] = mx / rho
                    u_out[b, 1, x, y, z] = my / rho
                    u_out[b, 2, x, y, z] = mz / rho


@njit(**_OPTS)
def set_equilibrium(f, rho, u, cf, w, prm):
    """``f = feq(rho, u)`` everywhere; rho ``(B, nx, ny, nz)``, u ``(B, 3, nx, ny, nz)``."""
    nb, q, nx, ny, nz = f.shape
    one = prm[P_ONE]
    k3 = prm[P_K3]
    k45 = prm[P_K45]
    k15 = prm[P_K15]
    for b in range(nb):
        for x in range(nx):
            for y in range(ny):
                for z in range(nz):
                    ux = u[b, 0, x, y, z]
                    uy = u[b, 1, x, y, z]
                    uz = u[b, 2, x, y, z]
                    usq = ux * ux + uy * uy + uz * uz
                    for i in range(q):
                        cu = cf[i, 0] * ux + cf[i, 1] * uy + cf[i, 2] * uz
                        f[b, i, x, y, z] = feq_scalar(w[i], rho[b, x, y, z], cu, usq, one, k3,
                                                      k45, k15)


@njit(cache=True, nogil=True, error_model="numpy")  # no fastmath: it would drop the NaN test
def impose_equilibrium(f, nodes, u, rho_fixed, cf, w, prm):
    """Set listed nodes to ``feq(rho, u)``; ``rho_fixed`` NaN means the node's own density.

    nodes: int64 ``(B, M)`` flat indices into ``(nx, ny, nz)`` (-1 = unused slot);
    u: ``(B, 3, M)``; rho_fixed: ``(B, M)``.
    """
    nb = f.shape[0]
    q = f.shape[1]
    ny = f.shape[3]
    nz = f.shape[4]
    one = prm[P_ONE]
    k3 = prm[P_K3]
    k45 = prm[P_K45]
    k15 = prm[P_K15]
    for b in range(nb):
        for m in range(nodes.shape[1]):
            n = nodes[b, m]
            if n < 0:
                continue
            # the flat index unravelled (f may have padded planes: no flat view of it)
            x = n // (ny * nz)
            y = (n // nz) % ny
            z = n % nz
            rho = rho_fixed[b, m]
            if math.isnan(rho):
                rho = f[b, 0, x, y, z] * 0
                for i in range(q):
                    rho += f[b, i, x, y, z]
            ux = u[b, 0, m]
            uy = u[b, 1, m]
            uz = u[b, 2, m]
            usq = ux * ux + uy * uy + uz * uz
            for i in range(q):
                cu = cf[i, 0] * ux + cf[i, 1] * uy + cf[i, 2] * uz
                f[b, i, x, y, z] = feq_scalar(w[i], rho, cu, usq, one, k3, k45, k15)


@njit(inline="always", cache=True, error_model="numpy")
def _wrap(s, n, periodic):
    """Index ``s`` mapped into ``[0, n)`` on a periodic axis, or -1 when outside a closed one."""
    if s < 0:
        return s + n if periodic else -1
    if s >= n:
        return s - n if periodic else -1
    return s


@njit(inline="always", cache=True, error_model="numpy")
def _outflow_source(s, n, periodic, face_lo, face_hi, face_kind):
    """Source index ``s`` on an axis of ``n`` nodes as the row's vector path reads it: wrapped on
    a periodic axis, clamped into the domain where it leaves through an OUTFLOW face (the
    outflow rule), -1 where it leaves through another face kind."""
    w = _wrap(s, n, periodic)
    if w >= 0:
        return w
    if face_kind[face_lo if s < 0 else face_hi] != OUTFLOW:
        return -1
    return 0 if s < 0 else n - 1


@njit(inline="always", cache=True, error_model="numpy")
def _row_path_exact(ntype, b, x, y, z, face_kind, ci, px, py):
    """True when the row's vector path computes NEAR node (b, x, y, z) exactly as the boundary
    rules do, so that the special-node pass may skip it: the node lies inside its row
    (``0 < z < nz - 1``), and every link either pulls from a non-SOLID node inside the domain
    or leaves it only through OUTFLOW faces across x or y, whose rule (pull from the source
    clamped into the domain) is the vector path's clamped neighbour row, and the clamped source
    is not SOLID. (A solid source, or a wall, velocity or pressure face crossed, needs the
    node's own rule.)"""
    nb, nx, ny, nz = ntype.shape
    if z <= 0 or z >= nz - 1:
        return False
    for i in range(1, ci.shape[0]):
        sx = _outflow_source(x - ci[i, 0], nx, px, 0, 1, face_kind)
        sy = _outflow_source(y - ci[i, 1], ny, py, 2, 3, face_kind)
        if sx < 0 or sy < 0 or ntype[b, sx, sy, z - ci[i, 2]] == SOLID:
            return False
    return True


@njit(**_OPTS)
def update_solid_region(f, ntype, usolid, mask, wall_u, ox, oy, oz, face_kind, ci, cf, w, prm):
    """Write a new solid mask into the region starting at (ox, oy, oz) and refill uncovered nodes.

    mask ``(B, rx, ry, rz)`` bool, wall_u ``(B, 3, rx, ry, rz)``. Refill rule: a node that was
    solid and is now fluid gets ``feq(rho_n, u_s)``, with ``rho_n`` the mean density of its fluid
    lattice neighbours (1 when it has none) and ``u_s`` the velocity the solid had there.
    Node flags (NEAR) and row flags must be refreshed afterwards (:func:`refresh_flags`).
    Returns the number of refilled nodes.
    """
    nb, q, nx, ny, nz = f.shape
    _, rx, ry, rz = mask.shape
    px = face_kind[0] == PERIODIC
    py = face_kind[2] == PERIODIC
    pz = face_kind[4] == PERIODIC
    one = prm[P_ONE]
    k3 = prm[P_K3]
    k45 = prm[P_K45]
    k15 = prm[P_K15]
    nrefill = 0
    for b in range(nb):
        for a in range(rx):
            for c in range(ry):
                for e in range(rz):
                    x = ox + a
                    y = oy + c
                    z = oz + e
                    if mask[b, a, c, e]:
                        ntype[b, x, y, z] = SOLID
                        for k in range(3):
                            usolid[b, k, x, y, z] = wall_u[b, k, a, c, e]
                    elif ntype[b, x, y, z] == SOLID:
                        ntype[b, x, y, z] = UNCOVERED
                        nrefill += 1
        if nrefill == 0:
            continue
        for a in range(rx):
            for c in range(ry):
                for e in range(rz):
                    x = ox + a
                    y = oy + c
                    z = oz + e
                    if ntype[b, x, y, z] != UNCOVERED:
                        continue
                    total = 0.0
                    count = 0
                    for i in range(1, q):
                        sx = _wrap(x + ci[i, 0], nx, px)
                        sy = _wrap(y + ci[i, 1], ny, py)
                        sz = _wrap(z + ci[i, 2], nz, pz)
                        if sx < 0 or sy < 0 or sz < 0:
                            continue
                        t = ntype[b, sx, sy, sz]
                        if t == SOLID or t == UNCOVERED:
                            continue
                        rho_n = 0.0
                        for j in range(q):
                            rho_n += f[b, j, sx, sy, sz]
                        total += rho_n
                        count += 1
                    rho = total / count if count > 0 else 1.0
                    ux = usolid[b, 0, x, y, z]
                    uy = usolid[b, 1, x, y, z]
                    uz = usolid[b, 2, x, y, z]
                    usq = ux * ux + uy * uy + uz * uz
                    rho_t = one * rho
                    for i in range(q):
                        cu = cf[i, 0] * ux + cf[i, 1] * uy + cf[i, 2] * uz
                        f[b, i, x, y, z] = feq_scalar(w[i], rho_t, cu, usq, one, k3, k45, k15)
        for a in range(rx):
            for c in range(ry):
                for e in range(rz):
                    x = ox + a
                    y = oy + c
                    z = oz + e
                    if ntype[b, x, y, z] == UNCOVERED:
                        ntype[b, x, y, z] = FLUID
                        for k in range(3):
                            usolid[b, k, x, y, z] = 0
    return nrefill


@njit(**_OPTS)
def refresh_flags(ntype, rowflag, rowspan, x0, x1, y0, y1, z0, z1, face_kind, ci):
    """Recompute NEAR flags of the non-solid nodes in the box [x0,x1) x [y0,y1) x [z0,z1) and
    the row flags of its rows (:data:`~mlprl.lbm.codes.ROW_PLAIN`: the row's vector path
    updates every node; :data:`~mlprl.lbm.codes.ROW_ENDS`: only a node at ``z = 0`` or
    ``nz - 1`` needs the special-node pass; :data:`~mlprl.lbm.codes.ROW_INNER`: a node inside the
    row does) and their spans ``rowspan[b, x, y] = (lo, hi)``: the inner nodes that need the
    pass lie in ``lo <= z < hi`` (``(1, 1)`` when there are none). A node is NEAR when one of
    its links has a solid source or leaves the domain through a non-periodic face; an inner NEAR
    node whose links only cross OUTFLOW faces across x or y (no solid source) needs no pass
    (:func:`_row_path_exact`), which spares the whole side faces of an outflow box. Box bounds may extend one node outside the domain
    (wrapped on periodic axes, skipped otherwise)."""
    nb, nx, ny, nz = ntype.shape
    q = ci.shape[0]
    px = face_kind[0] == PERIODIC
    py = face_kind[2] == PERIODIC
    pz = face_kind[4] == PERIODIC
    for b in range(nb):
        for xx in range(x0, x1):
            x = _wrap(xx, nx, px)
            if x < 0:
                continue
            for yy in range(y0, y1):
                y = _wrap(yy, ny, py)
                if y < 0:
                    continue
                for zz in range(z0, z1):
                    z = _wrap(zz, nz, pz)
                    if z < 0 or ntype[b, x, y, z] == SOLID:
                        continue
                    near = False
                    for i in range(1, q):
                        sx = _wrap(x - ci[i, 0], nx, px)
                        sy = _wrap(y - ci[i, 1], ny, py)
                        sz = _wrap(z - ci[i, 2], nz, pz)
                        if sx < 0 or sy < 0 or sz < 0 or ntype[b, sx, sy, sz] == SOLID:
                            near = True
                            break
                    ntype[b, x, y, z] = NEAR if near else FLUID
                flag = 0
                if ntype[b, x, y, 0] != FLUID or ntype[b, x, y, nz - 1] != FLUID:
                    flag = ROW_ENDS
                lo = 1
                hi = 1
                for z in range(1, nz - 1):
                    t = ntype[b, x, y, z]
                    if t != FLUID and not (t == NEAR and _row_path_exact(
                            ntype, b, x, y, z, face_kind, ci, px, py)):
                        flag = ROW_INNER
                        lo = z
                        break
                if flag == ROW_INNER:
                    for z in range(nz - 2, lo - 1, -1):
                        t = ntype[b, x, y, z]
                        if t != FLUID and not (t == NEAR and _row_path_exact(
                                ntype, b, x, y, z, face_kind, ci, px, py)):
                            hi = z + 1
                            break
                rowflag[b, x, y] = flag
                rowspan[b, x, y, 0] = lo
                rowspan[b, x, y, 1] = hi


@njit(**_OPTS)
def momentum_exchange(fprev, ntype, usolid, body, ox, oy, oz, center, face_kind, ci, cf, w, opp,
                      k6, out_force, out_moment):
    """Force and moment tensor the fluid exerted on the solid nodes of ``body`` in the last step.

    Galilean-invariant momentum exchange (Wen, Zhang, Tu, Wang & Fang 2014, J. Comput. Phys.
    266, 161): for every link from a solid node s to a fluid node x_f = s + c_i,
    ``F += f_out (c_opp - u_w) - f_in (c_i - u_w)`` with ``f_out = f*_opp(i)(x_f)`` (post-collision,
    towards the wall) and ``f_in`` the bounced-back population that the step gave x_f. Moments
    ``M[a, b] += r_a F_b`` with ``r`` the link midpoint minus ``center`` (3-D view coordinates).
    body: ``(B, rx, ry, rz)`` bool over the region at (ox, oy, oz).
    """
    nb, q, nx, ny, nz = fprev.shape
    _, rx, ry, rz = body.shape
    px = face_kind[0] == PERIODIC
    py = face_kind[2] == PERIODIC
    pz = face_kind[4] == PERIODIC
    for b in range(nb):
        fxs = 0.0
        fys = 0.0
        fzs = 0.0
        m = np.zeros((3, 3))
        for a in range(rx):
            for c in range(ry):
                for e in range(rz):
                    if not body[b, a, c, e]:
                        continue
                    x = ox + a
                    y = oy + c
                    z = oz + e
                    if ntype[b, x, y, z] != SOLID:
                        continue
                    uwx = float(usolid[b, 0, x, y, z])
                    uwy = float(usolid[b, 1, x, y, z])
                    uwz = float(usolid[b, 2, x, y, z])
                    for i in range(1, q):
                        sx = _wrap(x + ci[i, 0], nx, px)
                        sy = _wrap(y + ci[i, 1], ny, py)
                        sz = _wrap(z + ci[i, 2], nz, pz)
                        if sx < 0 or sy < 0 or sz < 0 or ntype[b, sx, sy, sz] == SOLID:
                            continue
                        rho = 0.0
                        for j in range(q):
                            rho += fprev[b, j, sx, sy, sz]
                        cx = float(cf[i, 0])
                        cy = float(cf[i, 1])
                        cz = float(cf[i, 2])
                        f_out = float(fprev[b, opp[i], sx, sy, sz])
                        f_in = f_out + k6 * w[i] * rho * (cx * uwx + cy * uwy + cz * uwz)
                        gx = -f_out * (cx + uwx) - f_in * (cx - uwx)
                        gy = -f_out * (cy + uwy) - f_in * (cy - uwy)
                        gz = -f_out * (cz + uwz) - f_in * (cz - uwz)
                        fxs += gx
                        fys += gy
                        fzs += gz
                        r0 = x + 0.5 * cx - center[0]
                        r1 = y + 0.5 * cy - center[1]
                        r2 = z + 0.5 * cz - center[2]
                        m[0, 0] += r0 * gx
                        m[0, 1] += r0 * gy
                        m[0, 2] += r0 * gz
                        m[1, 0] += r1 * gx
                        m[1, 1] += r1 * gy
                        m[1, 2] += r1 * gz
                        m[2, 0] += r2 * gx
                        m[2, 1] += r2 * gy
                        m[2, 2] += r2 * gz
        out_force[b, 0] = fxs
        out_force[b, 1] = fys
        out_force[b, 2] = fzs
        for a in range(3):
            for c in range(3):
                out_moment[b, a, c] = m[a, c]
