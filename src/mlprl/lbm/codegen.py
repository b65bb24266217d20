"""Generator of the unrolled per-cell collision functions and the fused row kernels.

The per-cell math (moments, equilibrium, collision, Guo forcing) of every lattice x collision pair
is emitted once, fully unrolled with the lattice's velocities and weights, as a scalar
``numba.njit(forceinline=True)`` function ``cell_<lattice>_<model>[_f]`` that takes the q
incoming populations (and the force) and returns the q post-collision populations (LLVM-level
inlining: numba types each function once, which roughly halves compile time against numba-IR
``inline="always"``). Both targets
call these same functions: the CPU row kernels ``step_<lattice>_<model>`` (emitted here, inner
loop over the contiguous axis, which LLVM vectorises) and the CUDA kernels of
:mod:`mlprl.lbm.kernels_cuda` (one thread per node). This is the sharing scheme of the CPU and
GPU back ends.

The output is the committed module :mod:`mlprl.lbm.kernels_generated`; regenerate it with
``python -m mlprl.lbm.codegen`` after changing this file (a test checks that it is current).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .lattice import LATTICE_NAMES, get_lattice

MODELS = ("bgk", "trt", "rbgk_smagorinsky")
_AX = "xyz"
#: items between the scratch rows of :func:`stream_row_source` (one cache line + 1 item is
#: used): two 64-byte lines of float32, four of float64
BUF_W = 32
# constants tuple passed to every cell function, in this order
CONSTS = ("one", "k3", "k45", "k15", "k9", "half", "cs2", "two", "omega", "omega_m", "tau0",
          "smag", "d3", "wc0", "wc1", "wc2", "wc3")


def _lin(coeffs, names) -> str:
    """'a - b + c' from integer coefficients in {-1, 0, 1} (no float literals: dtype stays)."""
    out = ""
    for k, n in zip(coeffs, names, strict=True):
        if k == 0:
            continue
        if k not in (-1, 1):
            raise ValueError("coefficients must be -1, 0 or 1")
        if not out:
            out = n if k == 1 else f"-{n}"
        else:
            out += f" + {n}" if k == 1 else f" - {n}"
    return out or "zero"


def _axes(lat) -> list[int]:
    """Axes of the solver's 3-D view that carry velocity components (2-D: x and z)."""
    return [0, 2] if lat.d == 2 else [0, 1, 2]


def _weight_class(lat) -> list[int]:
    norms = (lat.c * lat.c).sum(axis=1)
    return [int(n) for n in norms]


def cell_source(name: str, model: str, force: bool) -> str:
    """Source of one unrolled per-cell collision function."""
    lat = get_lattice(name)
    c = lat.c3
    q = lat.q
    ax = _axes(lat)
    wcls = _weight_class(lat)
    fn = f"cell_{name.lower()}_{model}" + ("_f" if force else "")
    fs = [f"f{i}" for i in range(q)]
    args = "fq" + (", fx, fy, fz" if force else "") + ", k"
    L = ["@njit(**_CELL_OPTS)", f"def {fn}({args}):"]
    L.append("    " + ", ".join(fs) + " = fq")
    L.append("    " + ", ".join(CONSTS) + " = k")
    L.append("    zero = one - one")
    L.append("    rho = " + " + ".join(fs))
    for a in ax:
        L.append(f"    m{_AX[a]} = " + _lin(c[:, a], fs))
    L.append("    inv = one / rho")
    for a in ax:
        if force:
            L.append(f"    u{_AX[a]} = (m{_AX[a]} + half * f{_AX[a]}) * inv")
        else:
            L.append(f"    u{_AX[a]} = m{_AX[a]} * inv")
    L.append("    usq = " + " + ".join(f"u{_AX[a]} * u{_AX[a]}" for a in ax))
    if force:
        L.append("    uf = " + " + ".join(f"u{_AX[a]} * f{_AX[a]}" for a in ax))
    us = [f"u{_AX[a]}" for a in ax]
    fcomp = [f"f{_AX[a]}" for a in ax]
    for i in range(q):
        L.append(f"    cu{i} = " + _lin([c[i, a] for a in ax], us))
        if force:
            L.append(f"    cf{i} = " + _lin([c[i, a] for a in ax], fcomp))
    if model == "bgk":
        L.append("    base = one - k15 * usq")
        if force:
            L.append("    pref = one - half * omega")
        for i in range(q):
            w = f"wc{wcls[i]}"
            L.append(f"    e{i} = {w} * rho * (base + k3 * cu{i} + k45 * cu{i} * cu{i})")
            expr = f"f{i} + omega * (e{i} - f{i})"
            if force:
                expr += f" + pref * {w} * (k3 * (cf{i} - uf) + k9 * cu{i} * cf{i})"
            L.append(f"    o{i} = {expr}")
    elif model == "trt":
        L.append("    base = one - k15 * usq")
        if force:
            L.append("    pp = one - half * omega")
            L.append("    pm = one - half * omega_m")
        done = set()
        for i in range(q):
            if i in done:
                continue
            j = int(lat.opp[i])
            done.update((i, j))
            w = f"wc{wcls[i]}"
            L.append(f"    ep = {w} * rho * (base + k45 * cu{i} * cu{i})")
            if i == j:
                expr = f"f{i} - omega * (f{i} - ep)"
                if force:
                    expr += f" - pp * {w} * k3 * uf"
                L.append(f"    o{i} = {expr}")
                continue
            L.append(f"    em = {w} * rho * k3 * cu{i}")
            L.append(f"    sp = omega * (half * (f{i} + f{j}) - ep)")
            L.append(f"    sm = omega_m * (half * (f{i} - f{j}) - em)")
            if force:
                L.append(f"    gs = {w} * pp * (k9 * cu{i} * cf{i} - k3 * uf)")
                L.append(f"    ga = {w} * pm * k3 * cf{i}")
                L.append(f"    o{i} = f{i} - sp - sm + gs + ga")
                L.append(f"    o{j} = f{j} - sp + sm + gs - ga")
            else:
                L.append(f"    o{i} = f{i} - sp - sm")
                L.append(f"    o{j} = f{j} - sp + sm")
    elif model == "rbgk_smagorinsky":
        pairs = [(a, b) for ia, a in enumerate(ax) for b in ax[ia:]]
        for a, b in pairs:
            coeffs = [int(c[i, a] * c[i, b]) for i in range(q)]
            eq = f"rho * (u{_AX[a]} * u{_AX[b]}" + (" + cs2)" if a == b else ")")
            L.append(f"    p{_AX[a]}{_AX[b]} = " + _lin(coeffs, fs) + f" - {eq}")
        norm = " + ".join(
            (f"p{_AX[a]}{_AX[b]} * p{_AX[a]}{_AX[b]}" if a == b
             else f"two * p{_AX[a]}{_AX[b]} * p{_AX[a]}{_AX[b]}") for a, b in pairs)
        L.append(f"    pnorm = math.sqrt({norm})")
        L.append("    om = one / (half * (tau0 + math.sqrt(tau0 * tau0 + smag * pnorm * inv)))")
        L.append("    keep = one - om")
        L.append("    base = one - k15 * usq")
        L.append("    ptr = " + " + ".join(f"p{_AX[a]}{_AX[a]}" for a in ax))
        if force:
            L.append("    ps = one - half * om")
        for i in range(q):
            w = f"wc{wcls[i]}"
            terms = []
            for a, b in pairs:
                p = f"p{_AX[a]}{_AX[b]}"
                if a == b:
                    if c[i, a] != 0:
                        terms.append(f"+ {p}")
                else:
                    s = int(c[i, a] * c[i, b])
                    if s != 0:
                        terms.append(("+ " if s > 0 else "- ") + f"two * {p}")
            qpi = " ".join(terms) if terms else ""
            qpi = (qpi[2:] if qpi.startswith("+ ") else ("-" + qpi[2:] if qpi else "zero"))
            L.append(f"    e{i} = {w} * rho * (base + k3 * cu{i} + k45 * cu{i} * cu{i})")
            expr = f"e{i} + keep * {w} * k45 * ({qpi} - cs2 * ptr)"
            if force:
                expr += f" + {w} * (ps * (k9 * cu{i} * cf{i} - k3 * uf) + half * k3 * cf{i})"
            L.append(f"    o{i} = {expr}")
    else:
        raise ValueError(f"model must be one of {list(MODELS)}, got {model!r}")
    L.append("    return (" + ", ".join(f"o{i}" for i in range(q)) + ",)")
    return "\n".join(L) + "\n"


def _src_index(cval: int, here: str, minus: str, plus: str) -> str:
    """Index of the pull source along an axis: ``x - c``."""
    return {0: here, 1: minus, -1: plus}[int(cval)]


def _row_parts(name: str, model: str) -> tuple[str, int, str, str, str]:
    """What the row functions' sources share: the kernel tag, q, the source and destination row
    argument lists and the cell's pull loads along z (``s_i[z - c_iz]``)."""
    lat = get_lattice(name)
    q = lat.q
    srcs = ", ".join(f"s{i}" for i in range(q))
    outs = ", ".join(f"d{i}" for i in range(q))
    loads = ", ".join(f"s{i}[{_src_index(lat.c3[i, 2], 'z', 'z - 1', 'z + 1')}]" for i in range(q))
    return f"{name.lower()}_{model}", q, srcs, outs, loads


def _cell_loops(tag: str, loads: str, store: str, ind: str, loop: str, index: str = "") -> list[str]:
    """The row functions' two cell loops, with and without forcing, at indent ``ind``: ``loop``
    heads each loop, ``index`` (optional) is its first body line, ``store`` writes ``o``."""
    body = ind + "        "
    head = [ind + "    " + loop] + ([body + index] if index else [])
    return ([ind + "if has_force:"] + head
            + [body + f"o = cell_{tag}_f(({loads},), g0[z], g1[z], g2[z], k)", store]
            + [ind + "else:"] + head
            + [body + f"o = cell_{tag}(({loads},), k)", store])


def row_source(name: str, model: str) -> str:
    """Source of the row-interior function: cells ``z0 <= z < z1`` of one row, raw pointers in.

    Compiled with every pointer argument ``noalias`` (:class:`mlprl.lbm.stack.NoAliasCompiler`,
    C's ``restrict``): the q source rows (old buffer) and the q output rows are disjoint, so LLVM
    vectorises the loop with no runtime alias checks and no staging copies.
    """
    tag, q, srcs, outs, loads = _row_parts(name, model)
    store = "\n".join(f"            d{i}[z] = o[{i}]" for i in range(q))
    L = ["@njit(pipeline_class=NoAliasCompiler, **_ROW_OPTS)",
         f"def row_{tag}({srcs},",
         f"        {outs}, g0, g1, g2, z0, z1, has_force, k):"]
    L += _cell_loops(tag, loads, store, "    ", "for z in range(z0, z1):")
    return "\n".join(L) + "\n"


def stream_row_source(name: str, model: str) -> str:
    """Source of the streaming-store row function: a whole row, written line by line with
    non-temporal stores (no read-for-ownership of the destination lines).

    ``stream_<lattice>_<model>(s.., d.., g0, g1, g2, ends, buf, nz, has_force, k)``: the row's
    cells are computed one cache line (``n = cells_per_line(d0)`` cells, a compile-time
    constant) at a time into the scratch rows ``buf[i * BUF_W:]`` (L1-resident, a heap array of
    the caller's chunk) and each line is copied to its destination row with one non-temporal
    store. Needs ``nz % n == 0``, ``nz >= 2 n`` and line-aligned destination rows; the two end
    nodes (wrapped ``z`` neighbours) are computed by the caller into ``ends[2 i + e]``
    (``e = 0``: ``z = 0``, ``e = 1``: ``z = nz - 1``). Every line computes exactly ``n`` cells
    with in-range reads (whole vectors, no scalar remainder): the first line computes cells
    ``1..n`` into slots ``1..n`` (slot 0 takes the end node), the last computes
    ``nz - n - 1..nz - 2`` into slots ``0..n - 1`` (slot ``n`` takes the other end node) and
    is stored from slot 1.

    Before computing a line, each of the q source rows is prefetched ``PREFETCH_LINES`` lines
    ahead (``prefetcht0``; rows are contiguous along ``y``, so near a row's end this reaches into
    the next row the thread computes): with q concurrent read streams per thread the hardware
    prefetchers fall behind. The function is compiled with :class:`WideNoAliasCompiler`
    (512-bit vectors: one line of float32 per register). Both measured in
    docs/performance-lbm.md.

    Two details decide whether LLVM vectorises the loop (checked with ``inspect_asm``): the
    scratch rows are ``BUF_W`` items apart, a literal (a runtime stride needs a run-time alias
    check per pair of the q rows, and LLVM gives up), and the scratch is a ``noalias`` argument,
    not a stack array (SROA splits a stack array into per-row slices addressed through
    selects, which the vectoriser cannot analyse).
    """
    tag, q, srcs, outs, loads = _row_parts(name, model)
    store = "\n".join(f"                buf[{i * BUF_W} + p + j] = o[{i}]" for i in range(q))
    L = ["@njit(pipeline_class=WideNoAliasCompiler, **_ROW_OPTS)",
         f"def stream_{tag}({srcs},",
         f"        {outs}, g0, g1, g2, ends, buf, nz, has_force, k):",
         "    n = cells_per_line(d0)",
         "    nl = nz // n",
         "    for line in range(nl):",
         "        zl = line * n",
         "        a = zl",
         "        p = 0",
         "        so = 0",
         "        if line == 0:",
         "            a = 1",
         "            p = 1",
         "        elif line == nl - 1:",
         "            a = zl - 1",
         "            so = 1"]
    L += [f"        prefetch_line(s{i}, zl + PREFETCH_LINES * n)" for i in range(q)]
    L += _cell_loops(tag, loads, store, "        ", "for j in range(n):", "z = a + j")
    L += ["        if line == 0:"]
    L += [f"            buf[{i * BUF_W}] = ends[{2 * i}]" for i in range(q)]
    L += ["        if line == nl - 1:"]
    L += [f"            buf[{i * BUF_W} + n] = ends[{2 * i + 1}]" for i in range(q)]
    L += [f"        stream_line(d{i}, zl, buf, {i * BUF_W} + so)" for i in range(q)]
    return "\n".join(L) + "\n"


def kernel_source(name: str, model: str, inline_boundary: bool | None = None) -> str:
    """Source of the fused CPU row kernel of one lattice x collision pair.

    Rows are addressed by raw pointers (:func:`mlprl.lbm.stack.row_pointer`: no negative-index
    wraparound, so plain vector loads, and valid for the solver's buffers with skewed planes,
    :func:`mlprl.lbm.stack.population_zeros`, whose numba views would carry a run-time stride
    that the loop vectoriser does not take); a row's interior is updated by the ``noalias``
    function of :func:`row_source`, its two end nodes inline.

    ``inline_boundary`` (default True, every lattice) says how the non-FLUID nodes are updated.
    True: by the serial special-node pass :func:`fix_rows_source` (the unrolled boundary gather
    of :func:`_fix_lines`, no call per node), called once per chunk after the chunk's store
    fence, so that every row streams. False (kept for comparison; the module does not emit it):
    rows holding a non-FLUID node stay on the plain path and those nodes go through the node
    function ``node_<tag>``, one call per node, which pays atomic reference-count updates of
    its array arguments (about 0.5 us per node: on the fish's 20x60x60 outflow window, 16 % of
    the nodes, that was two thirds of the step). (The gather once lived inside the parallel
    kernel, twice: numba's compile time of a parallel kernel grows steeply with its body, about
    120 s of CPU per D2Q9 variant then; as a separate serial function it adds about 20-30 s of
    CPU per 3-D variant.)
    """
    lat = get_lattice(name)
    inline = True if inline_boundary is None else bool(inline_boundary)
    c = lat.c3
    q = lat.q
    tag = f"{name.lower()}_{model}"
    cls = _weight_class(lat)
    wfirst = [cls.index(k) if k in cls else 0 for k in range(4)]
    L = ["@njit(parallel=True, **_OPTS)",
         f"def step_{tag}(fo, fn, ntype, rowflag, rowspan, usolid, face_kind, fu_x, fu_y, fu_z,",
         "        face_rho, force, has_force, ci, cf, w, opp, prm, nchunks, nt_min_bytes):",
         f'    """Fused pull stream-collide step, {name} {model} (generated)."""',
         "    nb = fo.shape[0]",
         "    nx = fo.shape[2]",
         "    ny = fo.shape[3]",
         "    nz = fo.shape[4]",
         "    px = face_kind[0] == PERIODIC",
         "    py = face_kind[2] == PERIODIC",
         "    pz = face_kind[4] == PERIODIC",
         "    k = (prm[P_ONE], prm[P_K3], prm[P_K45], prm[P_K15], prm[P_K9], prm[P_HALF], prm[P_CS2],",
         "         prm[P_TWO], prm[P_OMEGA], prm[P_OMEGA_MINUS], prm[P_TAU], prm[P_SMAG], prm[P_D3],",
         f"         w[{wfirst[0]}], w[{wfirst[1]}], w[{wfirst[2]}], w[{wfirst[3]}])",
         "    zero = prm[P_ZERO]"]
    L += ["    nrows = nb * nx * ny",
          # streaming (non-temporal) stores: whole aligned lines, large grids only
          "    cpl = LINE_BYTES // fn.itemsize",
          "    nt = (nz % cpl == 0 and nz >= 2 * cpl and array_address(fn) % LINE_BYTES == 0",
          "          and fn.size * fn.itemsize >= nt_min_bytes)",
          # per-chunk end-node values and line scratch of the streaming rows (one allocation)
          # (rows padded to whole lines: two threads never write one line)
          f"    evs = np.empty((nchunks, {-(-2 * q // BUF_W) * BUF_W}), dtype=fo.dtype)",
          f"    lbs = np.empty((nchunks, {q * BUF_W}), dtype=fo.dtype)"]
    L += ["    for ch in prange(nchunks):"]
    if not inline:  # the node function's gather scratch (the inline pass needs none)
        L += [f"        tmp = np.empty(({q}, 1), dtype=fo.dtype)"]
    L += ["        ev = evs[ch]",
          "        evp = array_pointer(ev)",
          "        lbp = array_pointer(lbs[ch])"]
    L += ["        r0 = ch * nrows // nchunks",
          "        r1 = (ch + 1) * nrows // nchunks",
          "        for r in range(r0, r1):",
          "            b = r // (nx * ny)",
          "            x = (r // ny) % nx",
          "            y = r % ny",
          "            xm = x - 1",
          "            if xm < 0:",
          "                xm = nx - 1 if px else 0",
          "            xp = x + 1",
          "            if xp >= nx:",
          "                xp = 0 if px else nx - 1",
          "            ym = y - 1",
          "            if ym < 0:",
          "                ym = ny - 1 if py else 0",
          "            yp = y + 1",
          "            if yp >= ny:",
          "                yp = 0 if py else ny - 1",
          "            fb = b if has_force else 0",
          "            fxr = x if has_force else 0",
          "            fyr = y if has_force else 0",
          "            special = rowflag[b, x, y] != ROW_PLAIN",
          "            stream = nt" + ("" if inline else " and not special")]
    for i in range(q):
        xi = _src_index(c[i, 0], "x", "xm", "xp")
        yi = _src_index(c[i, 1], "y", "ym", "yp")
        L.append(f"            s{i} = row_pointer(fo, b, {i}, {xi}, {yi})")
        L.append(f"            d{i} = row_pointer(fn, b, {i}, x, y)")
    L += [f"            g{a} = row_pointer(force, fb, {a}, fxr, fyr)" for a in range(3)]

    cell = f"cell_{tag}"
    srcs = ", ".join(f"s{i}" for i in range(q))
    dsts = ", ".join(f"d{i}" for i in range(q))

    def loads(zm: str, zp: str) -> str:
        return ", ".join(f"s{i}[{_src_index(c[i, 2], 'z', zm, zp)}]" for i in range(q))

    def end_store(e: str, store: str) -> list[str]:
        # an end node's post-collision values: into the row's end-node slots when the row
        # streams, else stored in place
        return ([f"{e}    if stream:"] + [f"{e}        ev[{2 * i} + e] = o[{i}]" for i in range(q)]
                + [f"{e}    else:"] + [f"{e}        {store.format(i=i)} = o[{i}]" for i in range(q)])

    def ends(indent: str, store: str) -> list[str]:
        # The row's two end nodes: FLUID end nodes here (no solid source and no link through a
        # non-periodic face, so their z neighbours wrap), updated inline (a call of the node
        # function would pay atomic reference-count updates of its array arguments, on cache
        # lines that all threads share); the others are left to the special-node pass below.
        # (A streaming row's slot of a non-FLUID end node streams a stale value, which that
        # pass overwrites after the chunk's store fence.)
        e = indent
        out = [f"{e}for e in range(2 if nz > 1 else 1):",
               f"{e}    z = 0 if e == 0 else nz - 1",
               f"{e}    if special and ntype[b, x, y, z] != FLUID:",
               f"{e}        continue",
               f"{e}    zm = z - 1 if z > 0 else nz - 1",
               f"{e}    zp = z + 1 if z < nz - 1 else 0",
               f"{e}    if has_force:",
               f"{e}        o = {cell}_f(({loads('zm', 'zp')},), g0[z], g1[z], g2[z], k)",
               f"{e}    else:",
               f"{e}        o = {cell}(({loads('zm', 'zp')},), k)"]
        return out + end_store(e, store)

    # interior cells: whole vectors first, then the last VEC cells once more as one vector
    # (a pull update is idempotent: recomputing a cell writes the same value) instead of a
    # scalar remainder of up to VEC - 1 cells, each as costly as most of a vector iteration.
    # (z bounds as computed ints: literal arguments would compile other specialisations.)
    call = (f"            row_{tag}({srcs},\n"
            f"                {dsts}, g0, g1, g2, {{lo}}, {{hi}}, has_force, k)")
    ind = "    "
    L += ["            z1 = min(nz, 1)",
          "            n = nz - 2",
          "            if stream:",
          "                pass",
          "            elif n >= VEC:",
          "                zv = z1 + n - n % VEC",
          ind + call.format(lo="z1", hi="zv").replace("\n", "\n" + ind),
          "                if zv < nz - 1:",
          2 * ind + call.format(lo="nz - 1 - VEC", hi="nz - 1").replace("\n", "\n" + 2 * ind),
          "            else:",
          ind + call.format(lo="z1", hi="nz - 1").replace("\n", "\n" + ind)]
    L += ends("            ", "d{i}[z]")
    # streaming rows: the whole row through line buffers and non-temporal stores
    L += ["            if stream:",
          f"                stream_{tag}({srcs},",
          f"                    {dsts}, g0, g1, g2, evp, lbp, nz, has_force, k)"]
    if not inline:
        L += [
              # rows holding a non-FLUID node (plain path): those nodes through the node function
              "            if special:",
              "                for z in range(nz):",
              "                    if ntype[b, x, y, z] != FLUID:",
              f"                        node_{tag}(fo, fn, tmp, b, x, y, z, ntype, usolid, face_kind,",
              "                                   fu_x, fu_y, fu_z, face_rho, force, has_force, ci, cf,",
              "                                   w, opp, prm, k, px, py, pz)",
              # this thread's streaming stores reach memory before the next step reads them
              "        if nt:",
              "            store_fence()"]
        return "\n".join(L) + "\n"
    L += [
          # this thread's streaming stores reach memory before the next step reads them (and
          # before the special nodes' plain stores of the pass below)
          "        if nt:",
          "            store_fence()",
          # rows holding non-FLUID nodes: those nodes in a second pass over the chunk's rows, one
          # call per chunk of :func:`fix_rows_source`'s function (a separate, serial function:
          # kept out of the parallel kernel, whose compile time grows steeply with its size)
          f"        fix_rows_{tag}(fo, fn, ntype, rowflag, rowspan, usolid, face_kind, fu_x, fu_y,",
          "                      fu_z, face_rho, force, has_force, w, prm, k, r0, r1, px, py, pz)"]
    return "\n".join(L) + "\n"


def fix_rows_source(name: str, model: str, batched: bool | None = None) -> str:
    """Source of the special-node pass of the inline-boundary step kernel, over rows r0 .. r1-1.

    The non-FLUID nodes of the rows holding any (row flags ``ROW_ENDS``: ``z = 0`` and
    ``nz - 1`` only; ``ROW_INNER``: also the row's span), after the chunk's streaming stores are
    fenced, so that every row streams and a node's plain stores land after the row's
    non-temporal ones. SOLID nodes keep their populations; the others get the unrolled boundary
    gather (:func:`_fix_lines`, inline: no call per node, which would pay atomic reference-count
    updates of its array arguments) and the cell function. Called once per chunk by the step
    kernel of :func:`kernel_source`.

    ``batched`` (default: 3-D lattices, which have the ``noalias`` row function of
    :func:`row_source`): the gathered populations of a row's nodes go into a scratch row and
    all of them collide in one call of that vectorised function, instead of one scalar cell
    update per node. The row function pulls ``s_i[z - c_iz]``, so node ``j`` of the scratch is
    stored at ``j + 1 - c_iz`` and computed at ``z = j + 1``: every node sees exactly its own
    gathered values (same cell function, same formulas as the scalar update).
    """
    lat = get_lattice(name)
    q = lat.q
    c = lat.c3
    tag = f"{name.lower()}_{model}"
    cell = f"cell_{tag}"
    batched = lat.d == 3 if batched is None else bool(batched)
    pops = ", ".join(f"v{i}" for i in range(q))
    L = ["@njit(**_ROW_OPTS)",
         f"def fix_rows_{tag}(fo, fn, ntype, rowflag, rowspan, usolid, face_kind, fu_x, fu_y,",
         "        fu_z, face_rho, force, has_force, w, prm, k, r0, r1, px, py, pz):",
         f'    """Special-node pass of step_{tag}, rows r0 .. r1 - 1 (generated)."""',
         "    nx = fo.shape[2]",
         "    ny = fo.shape[3]",
         "    nz = fo.shape[4]",
         "    b_one = prm[P_ONE]",
         "    b_two = prm[P_TWO]",
         "    b_k45 = prm[P_K45]",
         "    b_k15 = prm[P_K15]",
         "    b_k6 = prm[P_K6]"]
    if batched:
        # scratch rows: gathered populations (shifted by 1 - c_iz), results, forces, node z's
        L += [f"    sc = np.empty((1, {q}, 1, 1, nz + 4), dtype=fo.dtype)",
              f"    oc = np.empty((1, {q}, 1, 1, nz + 4), dtype=fo.dtype)",
              "    gc = np.zeros((1, 3, 1, 1, nz + 4), dtype=fo.dtype)",
              "    zs = np.empty(nz, dtype=np.int64)"]
        L += [f"    sp{i} = row_pointer(sc, 0, {i}, 0, 0)" for i in range(q)]
        L += [f"    op{i} = row_pointer(oc, 0, {i}, 0, 0)" for i in range(q)]
        L += [f"    gp{a} = row_pointer(gc, 0, {a}, 0, 0)" for a in range(3)]
    L += ["    for r in range(r0, r1):",
          "        b = r // (nx * ny)",
          "        x = (r // ny) % nx",
          "        y = r % ny",
          "        if rowflag[b, x, y] == ROW_PLAIN:",
          "            continue",
          "        inner = rowflag[b, x, y] == ROW_INNER"]
    L += [f"        d{i} = fn[b, {i}, x, y]" for i in range(q)]
    if batched:
        L += ["        kk = 0"]
    # three segments: the first end node, the inner span, the last end node
    L += ["        for seg in range(3):",
          "            za = 0",
          "            zc = 0",
          "            if seg == 0:",
          "                zc = 1",
          "            elif seg == 1 and inner:",
          "                za = rowspan[b, x, y, 0]",
          "                zc = rowspan[b, x, y, 1]",
          "            elif seg == 2 and nz > 1:",
          "                za = nz - 1",
          "                zc = nz",
          "            for z in range(za, zc):",
          "                t = ntype[b, x, y, z]",
          "                if t == FLUID:",
          "                    continue"]
    if batched:
        L += ["                if t == SOLID:"]
        L += [f"                    d{i}[z] = fo[b, {i}, x, y, z]" for i in range(q)]
        L += ["                    continue"]
        L += _fix_lines(lat, " " * 16)
        L += ["                zs[kk] = z"]
        L += [f"                sp{i}[kk + {1 - int(c[i, 2])}] = v{i}" for i in range(q)]
        L += ["                if has_force:"]
        L += [f"                    gp{a}[kk + 1] = force[b, {a}, x, y, z]" for a in range(3)]
        L += ["                kk += 1"]
        srcs = ", ".join(f"sp{i}" for i in range(q))
        outs = ", ".join(f"op{i}" for i in range(q))
        L += ["        if kk > 0:",
              f"            row_{tag}({srcs},",
              f"                {outs}, gp0, gp1, gp2, 1, kk + 1, has_force, k)",
              "            for j in range(kk):",
              "                z = zs[j]"]
        L += [f"                d{i}[z] = op{i}[j + 1]" for i in range(q)]
        return "\n".join(L) + "\n"
    L += ["                if t == SOLID:",
          "                    o = (" + ", ".join(f"fo[b, {i}, x, y, z]" for i in range(q)) + ",)",
          "                else:"]
    L += _fix_lines(lat, " " * 20)
    L += ["                    if has_force:",
          f"                        o = {cell}_f(({pops},), force[b, 0, x, y, z],",
          "                                     force[b, 1, x, y, z], force[b, 2, x, y, z], k)",
          "                    else:",
          f"                        o = {cell}(({pops},), k)"]
    L += [f"                d{i}[z] = o[{i}]" for i in range(q)]
    return "\n".join(L) + "\n"


def node_source(name: str, model: str) -> str:
    """Source of the full update of one node (gather + boundary rules + collision + store).

    Used by the CPU kernels' scalar path and, one thread per node, by the CUDA kernels.
    """
    lat = get_lattice(name)
    q = lat.q
    tag = f"{name.lower()}_{model}"
    pops = ", ".join(f"tmp[{i}, 0]" for i in range(q))
    L = ["@njit(**_CELL_OPTS)",
         f"def node_{tag}(fo, fn, tmp, b, x, y, z, ntype, usolid, face_kind, fu_x, fu_y, fu_z,",
         "        face_rho, force, has_force, ci, cf, w, opp, prm, k, px, py, pz):",
         "    t = ntype[b, x, y, z]",
         "    if t == SOLID:",
         f"        for i in range({q}):",
         "            fn[b, i, x, y, z] = fo[b, i, x, y, z]",
         "        return",
         "    if t == NEAR:",
         "        fix_node(fo, tmp, 0, b, x, y, z, ntype, usolid, face_kind, fu_x, fu_y, fu_z,",
         "                 face_rho, ci, cf, w, opp, prm)",
         "    else:",
         "        gather_node(fo, tmp, b, x, y, z, ci, px, py, pz)",
         "    if has_force:",
         f"        o = cell_{tag}_f(({pops},), force[b, 0, x, y, z], force[b, 1, x, y, z],",
         "                         force[b, 2, x, y, z], k)",
         "    else:",
         f"        o = cell_{tag}(({pops},), k)"]
    L += [f"    fn[b, {i}, x, y, z] = o[{i}]" for i in range(q)]
    return "\n".join(L) + "\n"


def _fix_lines(lat, ind: str) -> list[str]:
    """Lines of the step kernel that gather the q incoming populations ``v0 .. v{q-1}`` of one
    non-FLUID, non-SOLID node (b, x, y, z) with the boundary link rules: the rules of
    :func:`mlprl.lbm.kernels_cpu.fix_node` (and of the NumPy oracle) written out per link with
    the lattice's constant velocities, so that an axis a link does not move along needs no test
    and no loop runs over runtime velocity arrays.

    A link whose source leaves the domain through non-periodic faces takes the rule of the
    crossed face of smallest kind code (wall / velocity: moving bounce-back with the summed
    velocities of the crossed wall / velocity faces; pressure: anti-bounce-back at the face
    density; outflow: the source clamped into the domain); a link from a SOLID source gets
    moving-wall bounce-back with the solid's velocity; every other link is the plain pull
    (periodic axes wrap). Uses the kernel's ``b_one``, ``b_two``, ``b_k45``,
    ``b_k15``, ``b_k6``, ``px``, ``py``, ``pz``, ``nx``, ``ny``, ``nz``.
    """
    c = lat.c3
    q = lat.q
    opp = lat.opp
    hs = [f"h{i}" for i in range(q)]
    L = [f"h{i} = fo[b, {i}, x, y, z]" for i in range(q)]
    L.append("hzero = h0 - h0")
    L.append("nrho = " + " + ".join(hs))
    for a in range(3):
        L.append(f"nm{a} = " + _lin(c[:, a], hs).replace("zero", "hzero"))
    L += ["nux = nm0 / nrho", "nuy = nm1 / nrho", "nuz = nm2 / nrho",
          "nusq = nux * nux + nuy * nuy + nuz * nuz"]
    names = ("x", "y", "z")
    sizes = ("nx", "ny", "nz")
    per = ("px", "py", "pz")
    flags = ("ffa", "ffb", "ffc")
    # face velocity of face ``ff`` (of axis a) at this node, dotted with c
    fu_idx = ("fu_x[ff - 0, {k}, y, z]", "fu_y[ff - 2, {k}, x, z]", "fu_z[ff - 4, {k}, x, y]")
    for i in range(q):
        ci = [int(v) for v in c[i]]
        o = int(opp[i])
        if not any(ci):
            L.append(f"v{i} = h{i}")
            continue
        L.append(f"# link {i}: c = {tuple(ci)}")
        moving = [a for a in range(3) if ci[a]]
        for a in range(3):
            n = names[a]
            if ci[a] == 0:
                L.append(f"s{n} = {n}")
                continue
            L.append(f"s{n} = {n} - 1" if ci[a] > 0 else f"s{n} = {n} + 1")
            L.append(f"{flags[a]} = -1")
            if ci[a] > 0:
                L += [f"if s{n} < 0:", f"    if {per[a]}:", f"        s{n} += {sizes[a]}",
                      "    else:", f"        {flags[a]} = {2 * a}"]
            else:
                L += [f"if s{n} >= {sizes[a]}:", f"    if {per[a]}:",
                      f"        s{n} -= {sizes[a]}", "    else:",
                      f"        {flags[a]} = {2 * a + 1}"]
        L += ["done = False", f"v{i} = hzero",
              "if " + " or ".join(f"{flags[a]} >= 0" for a in moving) + ":",
              "    best = 99",
              "    bface = -1"]
        for a in moving:
            L += [f"    if {flags[a]} >= 0 and face_kind[{flags[a]}] < best:",
                  f"        best = face_kind[{flags[a]}]",
                  f"        bface = {flags[a]}"]
        L += ["    if best == WALL or best == VELOCITY:",
              "        cuw = hzero"]
        for a in moving:
            fk = f"face_kind[{flags[a]}]"
            dot = _lin(ci, [fu_idx[a].format(k=k) for k in range(3)]).replace("ff", flags[a])
            L += [f"        if {flags[a]} >= 0 and ({fk} == WALL or {fk} == VELOCITY):",
                  f"            cuw += {dot}"]
        cu = _lin(ci, ["nux", "nuy", "nuz"])
        L += [f"        v{i} = moving_bounce_back(fo[b, {o}, x, y, z], w[{i}], nrho, cuw, b_k6)",
              "        done = True",
              "    elif best == PRESSURE:",
              f"        v{i} = anti_bounce_back(fo[b, {o}, x, y, z], w[{i}], face_rho[bface],",
              f"                                {cu}, nusq, b_one, b_k45, b_k15, b_two)",
              "        done = True",
              "    else:  # outflow: pull from the node clamped into the domain",
              "        sx = min(max(sx, 0), nx - 1)",
              "        sy = min(max(sy, 0), ny - 1)",
              "        sz = min(max(sz, 0), nz - 1)"]
        cuw = _lin(ci, [f"usolid[b, {a}, sx, sy, sz]" for a in range(3)])
        L += ["if not done:",
              "    if ntype[b, sx, sy, sz] == SOLID:",
              f"        v{i} = moving_bounce_back(fo[b, {o}, x, y, z], w[{i}], nrho, {cuw}, b_k6)",
              "    else:",
              f"        v{i} = fo[b, {i}, sx, sy, sz]"]
    return [ind + ln for ln in L]


HEADER = '''"""GENERATED by ``python -m mlprl.lbm.codegen``; do not edit (edit codegen.py instead).

Unrolled per-cell collision functions (shared by the CPU and CUDA back ends) and the fused CPU
row kernels, one per lattice x collision model. See :mod:`mlprl.lbm.codegen`.
"""

# ruff: noqa
import math

import numpy as np
from numba import njit, prange

from .codes import (
    FLUID,
    NEAR,
    P_CS2,
    P_D3,
    P_HALF,
    P_K3,
    P_K9,
    P_K15,
    P_K45,
    P_K6,
    P_OMEGA,
    P_OMEGA_MINUS,
    P_ONE,
    P_SMAG,
    P_TAU,
    P_TWO,
    P_ZERO,
    PERIODIC,
    PRESSURE,
    ROW_INNER,
    ROW_PLAIN,
    SOLID,
    VELOCITY,
    WALL,
)
from .cell import anti_bounce_back, moving_bounce_back
from .kernels_cpu import fix_node, gather_node
from .stack import (
    LINE_BYTES,
    PREFETCH_LINES,
    NoAliasCompiler,
    WideNoAliasCompiler,
    array_address,
    array_pointer,
    cells_per_line,
    prefetch_line,
    row_pointer,
    store_fence,
    stream_line,
)


_OPTS = dict(cache=True, fastmath=True, nogil=True, error_model="numpy")
_CELL_OPTS = dict(cache=True, fastmath=True, error_model="numpy", forceinline=True)
_ROW_OPTS = dict(cache=True, fastmath=True, nogil=True, error_model="numpy")
#: cells per vector iteration of the row functions (8 float32 in a ymm register)
VEC = 8
'''


def module_source() -> str:
    parts = [HEADER]
    for name in LATTICE_NAMES:
        for model in MODELS:
            parts.append("\n\n" + cell_source(name, model, False))
            parts.append("\n\n" + cell_source(name, model, True))
            parts.append("\n\n" + node_source(name, model))
            parts.append("\n\n" + row_source(name, model))
            parts.append("\n\n" + stream_row_source(name, model))
            parts.append("\n\n" + fix_rows_source(name, model))
            parts.append("\n\n" + kernel_source(name, model))
    table = ["\n\nSTEP_KERNELS = {"]
    for name in LATTICE_NAMES:
        for model in MODELS:
            table.append(f'    ("{name}", "{model}"): step_{name.lower()}_{model},')
    table.append("}\n")
    cells = ["\nCELL_FUNCTIONS = {"]
    for name in LATTICE_NAMES:
        for model in MODELS:
            t = f"{name.lower()}_{model}"
            cells.append(f'    ("{name}", "{model}"): (cell_{t}, cell_{t}_f, node_{t}),')
    cells.append("}\n")
    return "".join(parts) + "\n".join(table) + "\n".join(cells)


GENERATED_PATH = Path(__file__).with_name("kernels_generated.py")


def main() -> None:
    GENERATED_PATH.write_text(module_source())
    print(f"wrote {GENERATED_PATH}")


if __name__ == "__main__":
    main()

_ = np  # numpy is used by generated code only through the header
