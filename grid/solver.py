"""Fixed-point current-injection solver for the three-phase network (runs twice per 1 ms step).

The system matrix holds everything linear: Ybus of the closed elements, device Norton admittances
(`NetworkSolver.set_shunt`), constant-Z loads and, as OpenDSS does, the nominal admittance of every
constant-PQ/I load. Each iteration then only corrects the PQ/I loads with a compensation current
``I_load(V) - Y_nom V``; the cached sparse LU supplies the network's response to it. With the nominal
admittance in the matrix the plain iteration contracts by ~5x per step; a chord (frozen-Jacobian
Newton) step takes over near the solution. Nothing in `solve` loops over loads in Python, and the
iteration runs in the space of the PQ/I load branches only (76 on the IEEE 123 feeder), using responses
precomputed with the LU. `solve_observed` (the simulation's hot path) applies the chord rotated to the present
branch-voltage angles (at off-nominal frequency every phasor turns in the 60 Hz frame, which a frozen
Jacobian of the |V|-dependent load laws does not follow) and rebuilds it when it stops contracting; it iterates
over the live (energised) load branches only, in per-unit coordinates that the caller keeps for its warm starts
(`BranchSolution.x` with its ``basis``).

Performance note: small complex matrix-vector products stall in multi-threaded OpenBLAS when the CPU is
contended; run the grid federate with ``OPENBLAS_NUM_THREADS=1``.

The LU is rebuilt only when the topology (switches), the energised set, a shunt or a constant-Z load scale
changes; `NetworkSolver.factorizations` counts the factorisations.
"""

from __future__ import annotations

import cmath
import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu

from grid.network import Network

__all__ = ["ANTIFLOAT_SIEMENS", "BranchSolution", "NetworkSolver", "SolveResult"]

#: Conductance (S) from every node to ground in the system matrix. It pins otherwise floating modes
#: (the zero sequence behind a delta-delta transformer such as XFM1 at 61s-610) at 0 V, which is what
#: OpenDSS reports, and perturbs currents by ~1e-9 S x 2.4 kV = 2.4 uA per node.
ANTIFLOAT_SIEMENS = 1e-9
# smallest |U_ii| / max |U_ii| accepted from the LU: the antifloat conductance sits ~1e-15 below the
# 1e6 S switch admittances, a truly floating island gives ~1e-20 or an exact zero
_SINGULAR_PIVOT_RATIO = 1e-18
_max = np.maximum.reduce
_dot = np.dot
# build the chord Jacobian once the plain fixed point is this close (pu); nearer the solution it is more exact
_CHORD_BUILD_PU = 1e-2
# the chord matrix is (2 x branches)^2 real numbers: beyond this many PQ/I branches, plain fixed point only
_CHORD_BRANCH_LIMIT = 400
# `solve_observed` rebuilds the chord Jacobian when a chord step reduces the residual by less than this factor
# (the load voltage magnitudes moved away from where it was built; rotation is compensated, see `_build_chord`)
_CHORD_REFRESH = 0.1
# `BranchSolution.vb_ref` is refined by a chord step when the final residual exceeds this fraction of the tolerance
# (below it the unrefined error fed back into the extrapolated warm starts stays well inside the tolerance: on the
# black-start run 0.1 halves the refinements of 1e-4 with the same iteration counts)
_REFINE_ABOVE = 0.1
# solves that reuse one measured rotation of the branch voltages (see `NetworkSolver._rotation`)
_ROT_REUSE = 4
# numpy's clip ufunc (private; np.clip's Python wrapper costs more than the two ufuncs it replaces): one call for
# min(max(m, lo), hi) in the load-law evaluation, ~2 % of a black-start step; NaN propagates as through
# np.maximum/np.minimum, the numbers are the same. Without it, the two public ufuncs.
_clip = getattr(getattr(getattr(np, "_core", np), "umath", None), "clip", None)


_NO_ROTATION = np.zeros(0, dtype=np.complex128)  # (the unset rotation's conjugate: never read)


@dataclass(frozen=True)
class SolveResult:
    """Outcome of `NetworkSolver.solve`.

    ``v``: node voltages (V, LN phasors; 0 where de-energised). ``residual``: largest update of a PQ/I load's
    terminal voltage in the last iteration, in pu of its rating (the fixed-point mismatch; all other node
    voltages are linear in the load currents). The caller decides what non-convergence means.
    """

    v: np.ndarray
    iterations: int
    residual: float
    converged: bool


class _Basis:
    """Coordinates of `BranchSolution.x`: per-unit voltages (``vb / V_rated``) of the live load branches.

    One per prepared factorisation (`NetworkSolver._prepare_observed`): the dead branches (de-energised
    Region 4, a third of the IEEE 123 vectors) are left out of the iteration, so a vector in these
    coordinates is only valid for the factorisation it came from; `to_volts`/`from_volts` convert.
    ``live`` is None when every branch is live (then no gather/scatter); ``vr`` None: plain volts, all branches
    (the sparse mode).
    """

    __slots__ = ("ivr", "live", "nb", "vr")

    def __init__(self, nb: int, live: np.ndarray | None, vr: np.ndarray | None, ivr: np.ndarray | None) -> None:
        self.nb = nb
        self.live = live
        self.vr = vr
        self.ivr = ivr

    def to_volts(self, x: np.ndarray) -> np.ndarray:
        """Branch voltages (V) of all PQ/I load branches (0 on the dead ones) from ``x``."""
        if self.vr is None:
            return x
        if self.live is None:
            return x * self.vr
        vb = np.zeros(self.nb, dtype=complex)
        vb[self.live] = x * self.vr
        return vb

    def from_volts(self, vb: np.ndarray) -> np.ndarray:
        """``x`` from branch voltages (V) of all PQ/I load branches."""
        if self.ivr is None:
            return np.asarray(vb, dtype=complex)
        return (vb if self.live is None else vb[self.live]) * self.ivr


class BranchSolution:
    """Outcome of `NetworkSolver.solve_observed`: voltages at the observed nodes and of the load branches.

    ``v_obs``: node voltages (V) at the nodes given to `NetworkSolver.observe`, in that order (repeats are
    solved once and copied); ``x``: the load-branch voltages in the solver's ``basis`` coordinates (per unit,
    live branches only: the cheap warm start of the next solve, ``solve_observed(vb0=x, basis=basis)``);
    ``vb``: the same in volts over all branches (computed on demand); ``full()`` computes all node voltages on
    demand (the same numbers `NetworkSolver.solve` returns).
    """

    __slots__ = ("_comp", "_en", "_inj", "_v_full", "_vb", "_w", "_zs", "basis", "converged", "iterations",
                 "residual", "v_obs", "x", "x_ref")

    def __init__(self, v_obs: np.ndarray, x: np.ndarray, iterations: int, residual: float, converged: bool,
                 full: tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray, np.ndarray | None],
                 basis: _Basis, v_full: np.ndarray | None = None) -> None:
        self._v_full = v_full
        self.v_obs = v_obs
        self.x = x
        self.basis = basis
        self._vb: np.ndarray | None = None
        self.iterations = iterations
        self.residual = residual
        self.converged = converged
        self._zs, self._inj, self._w, self._comp, self._en = full
        #: the best estimate of the exact fixed point (``x`` refined by one chord step where the iteration
        #: stopped with a residual well above round-off), for extrapolating warm starts; ``x`` is the
        #: branch voltage consistent with ``v_obs``
        self.x_ref = x

    @property
    def vb(self) -> np.ndarray:
        """PQ/I load-branch voltages (V, all branches; 0 where de-energised)."""
        if self._vb is None:
            self._vb = self.basis.to_volts(self.x)
        return self._vb

    @property
    def vb_ref(self) -> np.ndarray:
        """``x_ref`` in volts over all branches."""
        return self.vb if self.x_ref is self.x else self.basis.to_volts(self.x_ref)

    def full(self) -> np.ndarray:
        """All node voltages (V; 0 where de-energised)."""
        if self._v_full is not None:
            return self._v_full
        v = self._zs @ self._inj
        if self._w is not None and self._comp.size:
            v = v + self._w @ self._comp
        if self._en is not None:
            v *= self._en
        return v


def _interleaved(a: np.ndarray) -> np.ndarray:
    """Real matrix acting on interleaved (re, im) vectors as the complex matrix ``a`` acts on complex ones."""
    r = np.empty((2 * a.shape[0], 2 * a.shape[1]))
    r[0::2, 0::2] = a.real
    r[0::2, 1::2] = -a.imag
    r[1::2, 0::2] = a.imag
    r[1::2, 1::2] = a.real
    return r


def _incidence(a: np.ndarray, b: np.ndarray, n: int) -> sp.csr_matrix:
    """Node injection of branch currents flowing a -> b: -1 at a, +1 at b (ground row n dropped)."""
    m = a.size
    inc = sp.coo_matrix(
        (np.concatenate([-np.ones(m), np.ones(m)]), (np.concatenate([a, b]), np.tile(np.arange(m), 2))),
        shape=(n + 1, m),
    ).tocsr()
    return inc[:n]


def _chord_matrix(v: np.ndarray, m: np.ndarray, m_real: np.ndarray, k: np.ndarray, ynom: np.ndarray,
                  vmin: np.ndarray, vmax: np.ndarray, vlow: np.ndarray, slope: np.ndarray, npq: int,
                  nzd: int = 0) -> np.ndarray | None:
    """(I - M J)^-1 in interleaved real form for branch voltages ``v`` (per-unit magnitudes ``m``), where J is
    the Jacobian of the compensation currents (k·f(m) - ynom)·v (OpenDSS load laws, PQ branches first) and
    ``m_real`` the interleaved M; the last ``nzd`` branches are iterated constant-Z (f = 1); None if singular."""
    nb = v.size
    beta = np.zeros(nb)
    beta[:npq] = 1.0
    band = (m >= vmin) & (m <= vmax)
    mc = np.minimum(np.maximum(m, vmin), vmax)
    mc[:npq] *= mc[:npq]
    f = 1.0 / mc
    low = m < vmin
    if low.any():
        with np.errstate(divide="ignore", invalid="ignore"):
            f[low] = np.where(m[low] <= vlow[low], 1.0, (vlow[low] + slope[low] * (m[low] - vlow[low])) / m[low])
    fp = np.zeros(nb)
    fp[band] = -(1.0 + beta[band]) * m[band] ** (-2.0 - beta[band])
    mid = (m < vmin) & (m > vlow)
    gm = vlow[mid] + slope[mid] * (m[mid] - vlow[mid])
    fp[mid] = slope[mid] / m[mid] - gm / m[mid] ** 2
    if nzd:
        f[nb - nzd:] = 1.0
        fp[nb - nzd:] = 0.0
    mag = np.abs(v)
    u = np.divide(v, mag, out=np.zeros_like(v), where=mag > 0)
    a = k * (f + fp * m / 2.0) - ynom
    b = k * fp * m * u**2 / 2.0
    jb = np.empty((nb, 2, 2))
    jb[:, 0, 0] = a.real + b.real
    jb[:, 0, 1] = b.imag - a.imag
    jb[:, 1, 0] = a.imag + b.imag
    jb[:, 1, 1] = a.real - b.real
    # M_real · blockdiag(jb): each 2x2 block scales a pair of columns (as einsum "rjk,jkl->rjl", faster)
    m3 = m_real.reshape(2 * nb, nb, 2)
    mj: np.ndarray = np.empty((2 * nb, nb, 2))
    mj[:, :, 0] = m3[:, :, 0] * jb[:, 0, 0] + m3[:, :, 1] * jb[:, 1, 0]
    mj[:, :, 1] = m3[:, :, 0] * jb[:, 0, 1] + m3[:, :, 1] * jb[:, 1, 1]
    mj = mj.reshape(2 * nb, 2 * nb)
    try:
        kmat = np.linalg.inv(np.eye(2 * nb) - mj)
    except np.linalg.LinAlgError:
        return None
    if not np.all(np.isfinite(kmat)):
        return None
    return kmat


class _LiveLoads:
    """The PQ/I load-branch parameters restricted to the live branches (`NetworkSolver._prepare_observed`)."""

    __slots__ = ("c1", "k", "npq", "nzd", "slope", "vlow", "vmax", "vmin", "ynom")

    def __init__(self, solver: NetworkSolver, live: np.ndarray | None) -> None:
        def pick(a: np.ndarray) -> np.ndarray:
            return np.ascontiguousarray(a if live is None else a[live])

        self.k, self.ynom = pick(solver._c_k), pick(solver._c_ynom)
        self.vmin, self.vmax, self.vlow = pick(solver._c_vmin), pick(solver._c_vmax), pick(solver._c_vlow)
        self.slope = pick(solver._c_slope)
        self.c1 = self.vlow * (1.0 - self.slope)
        # (PQ branches come first; a subset keeps the order)
        self.npq = solver._c_npq if live is None else int(np.count_nonzero(live < solver._c_npq))
        nc = solver._c_a.size
        self.nzd = solver._c_nzd if live is None else int(np.count_nonzero(live >= nc - solver._c_nzd))


class NetworkSolver:
    """Solves ``Y V = I_norton + I_loads(V)`` on the energised part of a `Network`."""

    def __init__(
        self,
        network: Network,
        *,
        tol: float = 1e-8,
        max_iter: int = 50,
        antifloat_s: float = ANTIFLOAT_SIEMENS,
        chord: bool = True,
        dense_limit: int = 800,
    ) -> None:
        """``tol``: convergence threshold on the per-unit voltage update; ``max_iter`` caps the iterations.

        ``chord``: accelerate the fixed point with a frozen-Jacobian Newton (chord) step once it is near the
        solution (2-3 instead of 5-9 iterations); it falls back to the plain fixed point if not contracting.
        ``dense_limit``: with at most this many PQ/I load branches the iteration uses dense responses
        precomputed from the LU (fast, memory ~ branches x nodes); beyond, it back-substitutes with the sparse
        LU in every iteration (large user feeders).
        """
        if not (math.isfinite(tol) and tol > 0):
            raise ValueError(f"tol must be > 0, got {tol}")
        if max_iter < 1:
            raise ValueError(f"max_iter must be >= 1, got {max_iter}")
        if not (math.isfinite(antifloat_s) and antifloat_s >= 0):
            raise ValueError(f"antifloat_s must be >= 0 S, got {antifloat_s}")
        self.network = network
        self.tol = float(tol)
        self.max_iter = int(max_iter)
        self.antifloat_s = float(antifloat_s)
        self.use_chord = bool(chord)
        if dense_limit < 0:
            raise ValueError(f"dense_limit must be >= 0, got {dense_limit}")
        self.dense_limit = int(dense_limit)
        n = network.n_nodes
        self.n_nodes = n
        #: Number of LU factorisations so far (cache diagnostics; tests use it).
        self.factorizations = 0
        self._shunts: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        self._shunt_version = 0
        self._zload_version = 0
        self._factor_key: tuple[object, ...] | None = None
        self._factor_en: np.ndarray | None = None  # the energised array of the last `_ensure_factor` hit
        self._lu: object = None
        self._chord: np.ndarray | None = None
        self._m_real: np.ndarray | None = None
        self._dense = True
        self._inj_nodes = np.zeros(0, dtype=np.int64)  # nodes that ever received a Norton current
        self._en_f = np.ones(n)
        self._all_live = True
        self._obs = np.zeros(0, dtype=np.int64)  # nodes whose voltages `solve_observed` returns
        self._src: np.ndarray | None = None  # nodes of the compact injection vector (`observe(sources=...)`)
        self._obs_ready = False
        # `solve_observed`'s own chord, on the live branches in per-unit coordinates (see `_build_ochord`)
        self._ochord: np.ndarray | None = None
        self._ochord_cu = np.zeros(0, dtype=complex)  # conj(unit branch voltage) where it was built
        self._o_m_real: np.ndarray | None = None
        # see `_rotation`; the conjugate is read only while the rotation is set
        self._rot: tuple[np.ndarray | None, np.ndarray] = (None, _NO_ROTATION)
        self._rot_age = 0
        self._basis = _Basis(0, None, None, None)  # coordinates of `BranchSolution.x` (see `_prepare_observed`)
        self._expand_loads(frozenset())

    def _expand_loads(self, iterated_z: frozenset[str]) -> None:
        """Expand the loads into elementary branches (ground = index n of the padded voltage vector).

        Constant-Z loads go into the system matrix, except those named in ``iterated_z``, which join the
        iterated branches (after the PQ and constant-I ones) with the load law f = 1: their nominal admittance
        stays in the matrix and their compensation current (k·1 − Y_nom)·V is zero until a multiplier
        (`set_load_multipliers`) or a scale moves k, so scaling them needs no new factorisation.
        """
        network = self.network
        n = self.n_nodes
        a, b, s, vr, model, vmin, vmax, vlow, owner = [], [], [], [], [], [], [], [], []
        self._load_index: dict[str, int] = {}
        for k, ld in enumerate(network.loads):
            self._load_index[ld.name.lower()] = k
            nb = len(ld.branches)
            for na, nbb in ld.branches:
                a.append(n if na < 0 else na)
                b.append(n if nbb < 0 else nbb)
                s.append(complex(ld.p_w, ld.q_var) / nb)
                vr.append(ld.v_rated)
                model.append(ld.model)
                vmin.append(ld.vminpu)
                vmax.append(ld.vmaxpu)
                vlow.append(ld.vlowpu)
                owner.append(k)
        self._iterated_z = iterated_z
        self._c_mult: tuple[np.ndarray, np.ndarray] | None = None  # `set_load_multipliers`
        self._c_kparts: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None = None
        self._p_scale = np.ones(len(network.loads))
        self._q_scale = np.ones(len(network.loads))
        s_arr = np.asarray(s, dtype=complex)
        vr_arr = np.asarray(vr, dtype=float)
        model_arr = np.asarray(model, dtype=np.int64)
        a_arr = np.asarray(a, dtype=np.int64)
        b_arr = np.asarray(b, dtype=np.int64)
        owner_arr = np.asarray(owner, dtype=np.int64)
        y_nom = np.conj(s_arr) / vr_arr**2 if s_arr.size else np.zeros(0, complex)

        zit = np.isin(owner_arr, [k for k, ld in enumerate(network.loads) if ld.name.lower() in iterated_z])
        z = (model_arr == 2) & ~zit
        self._z = {"a": a_arr[z], "b": b_arr[z], "y": y_nom[z], "owner": owner_arr[z]}
        # PQ branches first, then constant-I ones (the iteration squares the magnitude of the first slice only),
        # then the iterated constant-Z ones (law 1: the last ``_c_nzd``)
        nz = np.concatenate([np.flatnonzero(model_arr == 1), np.flatnonzero(model_arr == 5),
                             np.flatnonzero((model_arr == 2) & zit)])
        self._c_npq = int(np.count_nonzero(model_arr == 1))
        self._c_nzd = int(np.count_nonzero((model_arr == 2) & zit))
        self._c_a = a_arr[nz]
        self._c_b = b_arr[nz]
        self._c_owner = owner_arr[nz]
        self._c_snom = s_arr[nz]
        self._c_vr = vr_arr[nz]
        self._c_inv_vr = 1.0 / vr_arr[nz]
        self._c_ynom = y_nom[nz]
        self._c_vmin = np.asarray(vmin, dtype=float)[nz]
        self._c_vmax = np.asarray(vmax, dtype=float)[nz]
        vlow_c = np.asarray(vlow, dtype=float)[nz]
        g_min = np.where(model_arr[nz] == 1, 1.0 / self._c_vmin, 1.0)  # |I| (pu of nominal) at vminpu
        self._c_vlow = vlow_c
        self._c_slope = (g_min - vlow_c) / (self._c_vmin - vlow_c)
        self._update_c_k()
        # node injection of the branch currents: -I at a, +I at b (ground row n dropped)
        self._c_inject = _incidence(self._c_a, self._c_b, n)
        self._z_inject = _incidence(self._z["a"], self._z["b"], n)
        self._vpad = np.zeros(n + 1, dtype=complex)
        self._sparse_basis = _Basis(self._c_a.size, None, None, None)  # (plain volts: `solve_observed`, sparse mode)

    # ----- configuration
    def set_shunt(self, key: str, nodes: np.ndarray, y: np.ndarray) -> None:
        """Stamp (or replace) a device's Norton admittance ``y`` (S, k×k) on node indices ``nodes``."""
        idx = np.asarray(nodes, dtype=np.int64).ravel()
        ym = np.asarray(y, dtype=complex)
        k = idx.size
        if ym.shape != (k, k):
            raise ValueError(f"shunt {key!r}: y must be {k}x{k} for {k} nodes, got shape {ym.shape}")
        if np.any((idx < 0) | (idx >= self.n_nodes)) or np.unique(idx).size != k:
            raise ValueError(f"shunt {key!r}: nodes must be distinct indices in 0..{self.n_nodes - 1}")
        if not np.all(np.isfinite(ym)):
            raise ValueError(f"shunt {key!r}: admittance must be finite")
        old = self._shunts.get(key)
        if old is not None and np.array_equal(old[0], idx) and np.array_equal(old[1], ym):
            return
        self._shunts[key] = (idx.copy(), ym.copy())
        self._shunt_version += 1

    def remove_shunt(self, key: str) -> None:
        """Remove a stamped shunt (a tripped or disconnected device)."""
        if key not in self._shunts:
            raise KeyError(f"no shunt {key!r}")
        del self._shunts[key]
        self._shunt_version += 1

    def set_load_scale(self, name: str | None, p_scale: float, q_scale: float | None = None) -> None:
        """Scale one load (``name``) or all (``None``): P by ``p_scale``, Q by ``q_scale`` (default: same)."""
        qs = p_scale if q_scale is None else q_scale
        for val, what in ((p_scale, "p_scale"), (qs, "q_scale")):
            if not (math.isfinite(val) and val >= 0):
                raise ValueError(f"{what} must be finite and >= 0, got {val}")
        if name is None:
            sel: slice | list[int] = slice(None)
        else:
            try:
                sel = [self._load_index[name.lower()]]
            except KeyError:
                raise KeyError(f"unknown load {name!r}") from None
        self._p_scale[sel] = p_scale
        self._q_scale[sel] = qs
        if np.isin(self._z["owner"], np.arange(len(self._p_scale))[sel]).any():
            self._zload_version += 1
        self._update_c_k()
        self._chord = None  # its Jacobian depends on the load powers
        self._ochord = None

    def _update_c_k(self) -> None:
        s = self._c_snom
        ps = self._p_scale[self._c_owner]
        qs = self._q_scale[self._c_owner]
        s_scaled = s.real * ps + 1j * s.imag * qs
        self._c_kbase = np.conj(s_scaled) * self._c_inv_vr**2
        self._apply_c_mult()

    def _apply_c_mult(self) -> None:
        """``_c_k`` from ``_c_kbase`` and the multipliers (Re k ∝ P, −Im k ∝ Q), and its live-branch copy."""
        kb = self._c_kbase
        if self._c_mult is None:
            self._c_k = kb
            self._c_kparts = None
        else:
            mp, mq = self._c_mult
            parts = self._c_kparts
            if parts is None or parts[0] is not kb:  # (new base: its parts and a product array of its own)
                parts = self._c_kparts = (kb, kb.real.copy(), kb.imag.copy(), np.empty_like(kb))
            _, kr, ki, k = parts
            np.multiply(kr, mp, out=k.real)
            np.multiply(ki, mq, out=k.imag)
            self._c_k = k
        o = getattr(self, "_o", None)
        if o is not None:  # (the live-branch copy `_solve_observed` iterates with)
            live = self._basis.live
            o.k = np.ascontiguousarray(self._c_k if live is None else self._c_k[live])

    def iterate_constant_z(self, names: Iterable[str]) -> None:
        """Move the named constant-Z loads into the iterated branches (see `_expand_loads`) so that
        `set_load_multipliers` reaches them; other loads are ignored.  Only before the first factorisation.

        The solution is the same fixed point (to the solver's tolerance): the load's current is Y·V either way.
        """
        want = frozenset(n.lower() for n in names) | self._iterated_z
        if want == self._iterated_z:
            return
        if self._lu is not None or self.factorizations:
            raise RuntimeError("iterate_constant_z must be called before the first solve")
        p_scale, q_scale = self._p_scale, self._q_scale
        self._expand_loads(want)
        self._p_scale, self._q_scale = p_scale, q_scale
        self._update_c_k()

    def load_scale(self, name: str) -> tuple[float, float]:
        """The P and Q scale (`set_load_scale`) one load is at now."""
        try:
            k = self._load_index[name.lower()]
        except KeyError:
            raise KeyError(f"unknown load {name!r}") from None
        return float(self._p_scale[k]), float(self._q_scale[k])

    def load_branches(self, name: str) -> np.ndarray:
        """Positions of a load's branches among the iterated (PQ, I, iterated Z) branches, the index space of
        `set_load_multipliers`; empty for a constant-Z load in the matrix."""
        try:
            k = self._load_index[name.lower()]
        except KeyError:
            raise KeyError(f"unknown load {name!r}") from None
        return np.flatnonzero(self._c_owner == k)

    @property
    def load_branch_nodes(self) -> np.ndarray:
        """First terminal node of each iterated load branch (a node, never ground: wye branches run node →
        ground, delta ones node → node)."""
        return self._c_a.copy()

    @property
    def n_load_branches(self) -> int:
        """Number of iterated load branches (the length of `set_load_multipliers`' arrays)."""
        return int(self._c_a.size)

    def set_load_multipliers(self, p_mult: np.ndarray | None, q_mult: np.ndarray | None = None) -> None:
        """Multiply the iterated load branches' P and Q (one factor per branch, see `load_branches`) on top of
        their scales, e.g. frequency dependence and cold-load pick-up; None (both) removes the multipliers.

        Called every step: the factorisation and the chord (a frozen Jacobian, refreshed by the iteration when
        it stops contracting) are kept, so only the fixed point's compensation currents change.
        """
        if p_mult is None and q_mult is None:
            self._c_mult = None
        else:
            nb = self._c_a.size
            mp = np.ones(nb) if p_mult is None else np.asarray(p_mult, dtype=float)
            mq = np.ones(nb) if q_mult is None else np.asarray(q_mult, dtype=float)
            if mp.shape != (nb,) or mq.shape != (nb,):
                raise ValueError(f"load multipliers need shape ({nb},), got {mp.shape} and {mq.shape}")
            self._c_mult = (mp, mq)
        self._apply_c_mult()

    # ----- matrix
    def _system_matrix(self, energized: np.ndarray) -> sp.csc_matrix:
        n = self.n_nodes
        ybus = self.network.ybus().tocoo()
        rows = [ybus.row.astype(np.int64)]
        cols = [ybus.col.astype(np.int64)]
        vals = [ybus.data]
        for idx, ym in self._shunts.values():
            r, c = np.meshgrid(idx, idx, indexing="ij")
            rows.append(r.ravel())
            cols.append(c.ravel())
            vals.append(ym.ravel())
        # load admittances: constant-Z loads scaled, nominal admittance of PQ/I loads
        zs = self._z
        zp = self._p_scale[zs["owner"]]
        zq = self._q_scale[zs["owner"]]
        yz = zs["y"].real * zp + 1j * zs["y"].imag * zq
        for aa, bb, yy in ((zs["a"], zs["b"], yz), (self._c_a, self._c_b, self._c_ynom)):
            rows += [aa, bb, aa, bb]
            cols += [aa, bb, bb, aa]
            vals += [yy, yy, -yy, -yy]
        rows.append(np.arange(n))
        cols.append(np.arange(n))
        vals.append(np.full(n, self.antifloat_s, dtype=complex))
        r = np.concatenate(rows)
        c = np.concatenate(cols)
        v = np.concatenate(vals)
        keep = (r < n) & (c < n)
        r, c, v = r[keep], c[keep], v[keep]
        # de-energised nodes: decoupled identity rows so the same factorisation returns V = 0 there
        live = energized[r] & energized[c]
        dead = np.flatnonzero(~energized)
        r = np.concatenate([r[live], dead])
        c = np.concatenate([c[live], dead])
        v = np.concatenate([v[live], np.ones(dead.size, dtype=complex)])
        return sp.csc_matrix((v, (r, c)), shape=(n, n))

    def _ensure_factor(self, energized: np.ndarray) -> bool:
        fk = self._factor_key
        # (fast path: the very array of the present factorisation, read-only so that it cannot have changed)
        if energized is self._factor_en and fk is not None and not energized.flags.writeable and (
                fk[0] == self.network.version and fk[1] == self._shunt_version and fk[2] == self._zload_version):
            return True
        key = (self.network.version, self._shunt_version, self._zload_version, energized.tobytes())
        if key == fk:
            self._factor_en = energized
            return True
        self._factor_key = None
        self._factor_en = None
        n = self.n_nodes
        self._en_f = energized.astype(float)
        self._all_live = bool(energized.all())
        try:
            lu = splu(self._system_matrix(energized))
        except RuntimeError:  # exactly singular
            self._lu = None
            return False
        pivots = np.abs(lu.U.diagonal())
        if not np.all(np.isfinite(pivots)) or pivots.min() <= _SINGULAR_PIVOT_RATIO * pivots.max():
            self._lu = None  # numerically singular: an energised island without any ground reference
            return False
        self.factorizations += 1
        self._lu = lu
        self._chord = None
        self._ochord = None
        self._dense = self._c_a.size <= self.dense_limit
        if not self._dense:
            self._factor_key = key
            self._factor_en = energized
            return True
        # Precomputed responses so that `solve` iterates in the (small) space of PQ/I load branches:
        #   V = Z rhs + W comp,  W = Z C  (C: branch incidence),  vb = vb(Z rhs) + M comp,  M = W[a] - W[b]
        inc = self._c_inject.toarray().astype(complex)
        w = lu.solve(inc) if inc.shape[1] else np.zeros((n, 0), dtype=complex)
        wp = np.vstack([w, np.zeros((1, w.shape[1]), dtype=complex)])
        self._w = w
        self._m = wp[self._c_a] - wp[self._c_b]
        self._m_real = _interleaved(self._m) if self._c_a.size <= _CHORD_BRANCH_LIMIT else None
        self._set_injection_nodes(np.concatenate([self._inj_nodes, *[i for i, _ in self._shunts.values()]]))
        self._factor_key = key
        self._factor_en = energized
        return True

    def _set_injection_nodes(self, nodes: np.ndarray) -> None:
        """Precompute the LU response to unit currents at ``nodes`` (where Norton currents are injected)."""
        n = self.n_nodes
        s_nodes = np.unique(nodes.astype(np.int64))
        eye = np.zeros((n, s_nodes.size), dtype=complex)
        eye[s_nodes, np.arange(s_nodes.size)] = 1.0
        self._zs = self._lu.solve(eye) if s_nodes.size else np.zeros((n, 0), dtype=complex)  # type: ignore[attr-defined]
        self._s_nodes = s_nodes
        self._inj_nodes = s_nodes
        outside = np.ones(n, dtype=bool)
        outside[s_nodes] = False
        self._outside_s = np.flatnonzero(outside)
        self._obs_ready = False

    def observe(self, nodes: np.ndarray, sources: np.ndarray | None = None) -> None:
        """Nodes whose voltages `solve_observed` returns (in this order; repeats allowed).

        ``sources``: distinct nodes at which the caller injects (its Norton sources, in its own order); then
        ``solve_observed(..., compact=True)`` takes the injections as a vector over these nodes only (saves
        building and gathering the full vector in every solve).
        """
        self._obs = np.asarray(nodes, dtype=np.int64).ravel().copy()
        if np.any((self._obs < 0) | (self._obs >= self.n_nodes)):
            raise ValueError(f"observed nodes must lie in 0..{self.n_nodes - 1}")
        if sources is not None:
            src = np.asarray(sources, dtype=np.int64).ravel().copy()
            if np.any((src < 0) | (src >= self.n_nodes)) or np.unique(src).size != src.size:
                raise ValueError(f"source nodes must be distinct indices in 0..{self.n_nodes - 1}")
            self._src = src
        else:
            self._src = None
        self._obs_ready = False

    def branch_voltages(self, v: np.ndarray) -> np.ndarray:
        """Voltages of the PQ/I load branches for node voltages ``v`` (the warm start `solve_observed` takes)."""
        vp = np.zeros(self.n_nodes + 1, dtype=complex)
        vp[: self.n_nodes] = v
        return vp[self._c_a] - vp[self._c_b]

    def _prepare_observed(self) -> None:
        """Responses restricted to the observed nodes and to the live load branches (dense mode only).

        `_solve_observed` iterates on per-unit voltages x = vb / V_rated of the live branches only (|x| is the
        load law's m and the residual directly; the dead branches carry exact zeros, which only cost time):
        the branch rows of the linear response scaled by 1/V_rated, M -> M' = D M D^-1 on the live block
        (M is block diagonal live/dead: dead nodes are decoupled identity rows of the system matrix), and M
        stacked over the observed rows of W, so that one product gives the fixed-point image and the observed
        voltages, both acting on the per-unit compensation comp' = comp / V_rated.  The energised-node masks
        are folded into the matrices (multiplying by 1 or 0 is exact): the observed rows carry ``en`` of their
        node, the compact-source columns ``en`` of their source node.  Repeated observed nodes are solved
        once (``_obs_rep`` copies them out).
        """
        if self._src is not None and not np.isin(self._src, self._s_nodes).all():
            self._set_injection_nodes(np.concatenate([self._s_nodes, self._src]))  # (resets _obs_ready)
        zs = self._zs
        zp = np.vstack([zs, np.zeros((1, zs.shape[1]), dtype=complex)])
        nb = self._c_a.size
        uniq, first, inverse = np.unique(self._obs, return_index=True, return_inverse=True)
        order = np.argsort(first)  # distinct observed nodes in order of first appearance
        obs_u = uniq[order]
        rank = np.empty(order.size, dtype=np.int64)
        rank[order] = np.arange(order.size)
        rep = rank[inverse.ravel()]
        self._obs_rep = None if rep.size == obs_u.size else rep
        if self._all_live:
            live = None
            en_obs = None
        else:
            en_pad = np.append(self._en_f, 0.0)
            # both ends of a load branch lie on one bus (phase-ground or phase-phase): one energised state
            en_b = np.maximum(en_pad[self._c_a], en_pad[self._c_b])
            live = np.flatnonzero(en_b)
            en_obs = self._en_f[obs_u]
            self._en_s = self._en_f[self._s_nodes]
        sel = slice(None) if live is None else live
        ca, cb = self._c_a[sel], self._c_b[sel]
        vr, ivr = self._c_vr[sel], self._c_inv_vr[sel]
        w = self._w[:, sel]
        w_obs = w[obs_u]
        zs_obs = zs[obs_u]
        if en_obs is not None:
            w_obs = w_obs * en_obs[:, None]
            zs_obs = zs_obs * en_obs[:, None]
        # linear response: per-unit live-branch rows stacked over the observed-node rows
        lin = np.vstack([(zp[ca] - zp[cb]) * ivr[:, None], zs_obs])
        m_pu = (self._m if live is None else self._m[np.ix_(live, live)]) * ivr[:, None] * vr[None, :]
        mw = np.vstack([m_pu, w_obs * vr[None, :]])
        # [linear response | M', W_obs'] acting on [injections; comp']: one product per evaluation
        self._big = np.ascontiguousarray(np.hstack([lin, mw]))
        # and for all node voltages (`BranchSolution.full`): [Z_s | W'] on the same vector, masked rows
        en_rows = self._en_f[:, None]
        w_full = w * vr[None, :]
        self._big_full = np.ascontiguousarray(np.hstack([zs, w_full]) * en_rows)
        if self._src is not None:
            pos = np.searchsorted(self._s_nodes, self._src)
            en_src = self._en_f[self._src]
            self._big_src = np.ascontiguousarray(np.hstack([lin[:, pos] * en_src, mw]))
            self._big_full_src = np.ascontiguousarray(np.hstack([zs[:, pos] * en_src, w_full]) * en_rows)
        nl = vr.size
        self._basis = _Basis(nb, live, vr, ivr)
        self._o = _LiveLoads(self, live)
        self._o_m_real = _interleaved(m_pu) if self._m_real is not None and nl <= _CHORD_BRANCH_LIMIT else None
        self._ochord = None
        self._rot = (None, _NO_ROTATION)
        f = np.empty(nl)
        self._buf = (np.empty(nl), f, np.empty(nl, dtype=bool), np.empty(nl), np.empty(nl, dtype=complex),
                     np.empty(nl), f[:self._o.npq])
        # With vminpu < 1 and vlowpu < vminpu (slope > 1) the below-vminpu factor slope + c1 / max(m, vlow)
        # rises with m while the band factor falls, and they meet at vminpu: the load law is then the smaller
        # of the two on every branch (no mask needed); else the masked form
        o = self._o
        self._low_by_min = bool(np.all(o.vmin < 1.0) and np.all(o.vlow < o.vmin))
        self._obs_ready = True

    def shifted_warm_start(self, x: np.ndarray, d_inj: np.ndarray) -> np.ndarray | None:
        """A warm start for a compact `solve_observed` whose first ``len(d_inj)`` source injections moved by
        ``d_inj`` (A) from those of the solution ``x`` (`BranchSolution.x`, the present factorisation's basis).

        The fixed-point image moves by the linear response L·ΔI of the live-branch voltages (the first columns
        of the compact system), so F(x) = x − G(x) becomes −L·ΔI at the old solution; one chord (frozen-Jacobian
        Newton) step then includes the loads' response too: x + R K R^-1 L·ΔI (plain x + L·ΔI without a chord).
        Only the start of the iteration, never its fixed point.  None unless the compact dense path is prepared.
        """
        if self._src is None or not self._dense or not self._obs_ready or x.size != self._o.k.size:
            return None
        nb = x.size
        dx = _dot(self._big_src[:nb, :d_inj.size], d_inj)
        chord = self._ochord
        if chord is not None:
            rot, rot_c = self._rot
            if rot is None:
                rot, rot_c = self._rotation(x, np.abs(x))
            dx *= rot_c
            dx = _dot(chord, dx.view(np.float64)).view(np.complex128)
            dx *= rot
        dx += x
        return dx

    def observed_basis(self, energized: np.ndarray) -> _Basis | None:
        """The coordinates of `BranchSolution.x` for the factorisation of ``energized`` (None if singular)."""
        if not self._ensure_factor(np.asarray(energized, dtype=bool)):
            return None
        if not self._dense:
            return self._sparse_basis
        if not self._obs_ready:
            self._prepare_observed()
        return self._basis

    def _build_chord(self, vb: np.ndarray) -> np.ndarray | None:
        """Inverse Jacobian of F(vb) = vb - G(vb) at ``vb`` in interleaved real form (re, im per branch).

        The load laws are not complex-differentiable (they depend on |V|), so d comp = A dV + B conj(dV);
        a step is then ``vb -= K F`` with K = (I - M J)^-1, reused while it keeps contracting.
        """
        if self._m_real is None:
            return None
        kmat = _chord_matrix(vb, np.abs(vb) * self._c_inv_vr, self._m_real, self._c_k, self._c_ynom, self._c_vmin,
                             self._c_vmax, self._c_vlow, self._c_slope, self._c_npq, self._c_nzd)
        if kmat is not None:
            self._chord = kmat
        return kmat

    def _build_ochord(self, x: np.ndarray) -> np.ndarray | None:
        """`_build_chord` for `_solve_observed`: at per-unit live-branch voltages ``x``, on M' = D M D^-1.

        The Jacobian of comp' = comp / V_rated with respect to x = vb / V_rated is that of comp with respect to
        vb (per-branch scalings commute with its 2x2 blocks), so this is D K D^-1 of the volts chord.
        The load laws are rotation covariant (comp(v·r) = comp(v)·r for |r| = 1): at branch voltages turned by
        r per branch, the Jacobian is R J R^-1 (R = diag(r)), exactly so where a whole island turns
        (off-nominal frequency in the 60 Hz frame); `_solve_observed` steps with R K R^-1, r measured against
        the unit phasors kept here.
        """
        if self._o_m_real is None:
            return None
        o = self._o
        mag = np.abs(x)
        kmat = _chord_matrix(x, mag, self._o_m_real, o.k, o.ynom, o.vmin, o.vmax, o.vlow, o.slope, o.npq, o.nzd)
        if kmat is None:
            return None
        self._ochord = kmat
        self._ochord_cu = np.divide(x, mag, out=np.zeros_like(x), where=mag > 0).conj()
        self._rot = (None, _NO_ROTATION)
        return kmat

    # ----- solve
    def load_injections(self, v: np.ndarray) -> np.ndarray:
        """Current (A) the loads inject into each node at voltages ``v`` (negative where they consume)."""
        n = self.n_nodes
        vp = np.zeros(n + 1, dtype=complex)
        vp[:n] = v
        out = self._c_inject @ self._branch_current(vp) if self._c_a.size else np.zeros(n, dtype=complex)
        zs = self._z
        if zs["a"].size:
            yz = zs["y"].real * self._p_scale[zs["owner"]] + 1j * zs["y"].imag * self._q_scale[zs["owner"]]
            out = out + self._z_inject @ (yz * (vp[zs["a"]] - vp[zs["b"]]))
        return out

    def _admittance_factor(self, m: np.ndarray) -> np.ndarray:
        """Load current over ``Y_nom V`` as a function of ``m = |V| / V_rated`` (OpenDSS's load laws).

        Between vminpu and vmaxpu: 1/m^2 (PQ) or 1/m (const I); above vmaxpu the constant Z matching the
        limit; between vlowpu and vminpu the current magnitude is interpolated linearly from its vminpu value
        down to the nominal-Z current at vlowpu; below vlowpu the nominal Z.
        """
        mc = np.minimum(np.maximum(m, self._c_vmin), self._c_vmax)
        npq = self._c_npq
        mc[:npq] *= mc[:npq]
        f = 1.0 / mc
        low = m < self._c_vmin
        if low.any():
            f[low] = self._low_factor(m[low], low)
        if self._c_nzd:
            f[f.size - self._c_nzd:] = 1.0
        return f

    def _apply_low(self, m: np.ndarray, low: np.ndarray, f: np.ndarray) -> None:
        """``f[low] = _low_factor(m[low], low)`` without fancy indexing (the iteration's hot path).

        Evaluated on every branch and copied where ``low``: the same operations per element, so the same
        numbers; the caller suppresses the floating-point warnings of the unused elements.
        """
        t = m - self._c_vlow
        t *= self._c_slope
        t += self._c_vlow
        t /= m
        t[m <= self._c_vlow] = 1.0
        np.copyto(f, t, where=low)

    def _low_factor(self, m: np.ndarray, low: np.ndarray) -> np.ndarray:
        vlow = self._c_vlow[low]
        g = vlow + self._c_slope[low] * (m - vlow)
        with np.errstate(divide="ignore", invalid="ignore"):
            return np.where(m <= vlow, 1.0, g / m)

    def _branch_current(self, vp: np.ndarray) -> np.ndarray:
        vb = vp[self._c_a] - vp[self._c_b]
        return self._c_k * self._admittance_factor(np.abs(vb) * self._c_inv_vr) * vb

    def solve(
        self, injections: np.ndarray, *, energized: np.ndarray, v0: np.ndarray | None = None
    ) -> SolveResult:
        """Node voltages for Norton source currents ``injections`` (A per node) on the ``energized`` nodes.

        ``v0`` warm-starts the iteration (e.g. the previous step's voltages); without it the first iterate is
        the linear solution with every load at its nominal admittance.
        """
        n = self.n_nodes
        energized = np.asarray(energized, dtype=bool)
        injections = np.asarray(injections)
        if injections.shape != (n,) or energized.shape != (n,):
            raise ValueError(f"injections and energized must have shape ({n},)")
        if not self._ensure_factor(energized):
            return SolveResult(np.zeros(n, dtype=complex), 0, math.inf, False)
        en = None if self._all_live else self._en_f
        if not self._dense:
            return self._solve_sparse(injections, en, v0)
        ca, cb = self._c_a, self._c_b
        with np.errstate(all="ignore"):
            # linear response to the Norton currents: cheap when they sit on shunt nodes (devices, source)
            s_nodes = self._s_nodes
            inj_s = injections[s_nodes]
            if np.count_nonzero(injections) > np.count_nonzero(inj_s):
                # currents at new nodes (e.g. a grid-following inverter without a shunt): remember them
                new = self._outside_s[injections[self._outside_s] != 0]
                self._set_injection_nodes(np.concatenate([self._s_nodes, new]))
                s_nodes = self._s_nodes
                inj_s = injections[s_nodes]
            v_lin = self._zs @ (inj_s if en is None else inj_s * en[s_nodes])
            vp = self._vpad
            vp[:n] = v_lin
            vb_lin = vp[ca] - vp[cb]
            if v0 is None:
                vb = np.zeros_like(vb_lin)
            else:
                vp[:n] = v0 if en is None else v0 * en
                vb = vp[ca] - vp[cb]
            m_mat = self._m
            k, ynom = self._c_k, self._c_ynom
            inv_vr, vmin, vmax, npq = self._c_inv_vr, self._c_vmin, self._c_vmax, self._c_npq
            nzd = self._c_nzd
            comp = np.zeros_like(vb)
            residual = 0.0 if vb.size == 0 else math.inf
            converged = vb.size == 0
            chord = self._chord
            built = False
            it = 0
            for it in range(1, self.max_iter + 1):  # noqa: B007
                if converged:
                    break
                # OpenDSS load laws (see _admittance_factor, inlined for speed); comp = I - Y_nom V
                m = np.abs(vb)
                m *= inv_vr
                mc = np.maximum(m, vmin)
                np.minimum(mc, vmax, out=mc)
                mc[:npq] *= mc[:npq]
                f = 1.0 / mc
                low = m < vmin
                if low.any():
                    self._apply_low(m, low, f)
                if nzd:
                    f[f.size - nzd:] = 1.0
                comp = k * f
                comp -= ynom
                comp *= vb
                g = m_mat @ comp  # fixed-point image G(vb) = vb_lin + M comp(vb)
                g += vb_lin
                fx = vb - g
                dv = np.abs(fx)
                dv *= inv_vr
                prev, residual = residual, float(dv.max())
                if not math.isfinite(residual):
                    break
                if residual < self.tol:
                    converged = True
                    break
                if chord is not None and residual < prev:
                    # chord (frozen-Jacobian Newton) step on F(vb) = vb - G(vb)
                    vb = vb - (chord @ fx.view(np.float64)).view(np.complex128)
                    continue
                if chord is not None:  # not contracting: finish with the plain fixed point
                    chord = None
                    self._chord = None
                vb = g
                if (
                    self._m_real is not None
                    and self.use_chord
                    and self._chord is None
                    and not built
                    and residual < _CHORD_BUILD_PU
                ):
                    chord = self._build_chord(vb)
                    built = True
            v = v_lin + self._w @ comp if comp.size else v_lin
            if en is not None:
                v *= en
        if converged and not np.all(np.isfinite(v)):
            converged = False
        return SolveResult(v, it, residual, converged)

    def solve_observed(
        self, injections: np.ndarray | list[complex], *, energized: np.ndarray, vb0: np.ndarray | None = None,
        basis: _Basis | None = None, shunt_nodes_only: bool = False, fp_errstate: bool = True, compact: bool = False,
        refine: bool = True,
    ) -> BranchSolution:
        """`solve` returning only the observed node voltages and the load-branch voltages (the hot path).

        The fixed point is the same as `solve`'s; ``vb0`` warm-starts it: branch voltages in volts over all
        PQ/I load branches (e.g. `branch_voltages`, ``BranchSolution.vb``), or, given ``basis``, in those
        coordinates (``BranchSolution.x`` / ``x_ref`` with their ``basis``: no conversion while the
        factorisation is unchanged).  Skipping the full node-voltage product (nodes × branches) is most of
        the saving; `BranchSolution.full` does it on demand.  ``shunt_nodes_only``: the caller guarantees
        that currents are injected only at nodes carrying a shunt (skips the check for new injection nodes);
        ``fp_errstate=False``: the caller already suppresses numpy's overflow/invalid/divide warnings;
        ``compact``: ``injections`` are given at the ``sources`` nodes of `observe` only (in that order; an
        array or a list of numbers);
        ``refine=False``: ``BranchSolution.x_ref`` is ``x`` (the caller does not extrapolate from it).
        """
        n = self.n_nodes
        if compact and self._src is None:
            raise ValueError("compact injections need observe(..., sources=...)")
        if not self._ensure_factor(energized):
            return self._no_solution()
        if not self._dense:  # large feeders: the sparse iteration, then pick the observed values
            if compact:
                full_inj = np.zeros(n, dtype=complex)
                full_inj[self._src] = injections
                injections = full_inj
            if vb0 is not None and basis is not None:
                vb0 = basis.to_volts(vb0)
            en = None if self._all_live else self._en_f
            res = self._solve_sparse(np.asarray(injections), en, None, vb0=vb0)
            zero = np.zeros((n, 0), dtype=complex)
            return BranchSolution(res.v[self._obs], self.branch_voltages(res.v), res.iterations, res.residual,
                                  res.converged, (zero, np.zeros(0, dtype=complex), zero,
                                                  np.zeros(0, dtype=complex), None), self._sparse_basis, v_full=res.v)
        if fp_errstate:
            with np.errstate(all="ignore"):
                return self._solve_observed(injections, vb0, basis, shunt_nodes_only, compact, refine)
        return self._solve_observed(injections, vb0, basis, shunt_nodes_only, compact, refine)

    def _no_solution(self) -> BranchSolution:
        """The non-converged `BranchSolution` of a singular network."""
        n = self.n_nodes
        return BranchSolution(np.zeros(self._obs.size, dtype=complex), np.zeros(self._c_a.size, dtype=complex),
                              0, math.inf, False,
                              (np.zeros((n, 0), dtype=complex), np.zeros(0, dtype=complex),
                               np.zeros((n, 0), dtype=complex), np.zeros(0, dtype=complex), None),
                              self._sparse_basis)

    def solve_observed_src(self, injections: list[complex] | np.ndarray, energized: np.ndarray,
                           vb0: np.ndarray | None, basis: _Basis | None, refine: bool = True) -> BranchSolution:
        """``solve_observed(injections, energized=energized, vb0=vb0, basis=basis, compact=True,
        fp_errstate=False, refine=refine)``, with positional arguments: `GridSim`'s per-step call (two per
        1 ms step; the general entry's keyword handling and mode checks cost ~1 µs a call there)."""
        if self._src is not None and self._dense:
            if not self._ensure_factor(energized):
                return self._no_solution()
            if self._dense:  # (a new factorisation may have changed the mode)
                return self._solve_observed(injections, vb0, basis, True, True, refine)
        return self.solve_observed(injections, energized=energized, vb0=vb0, basis=basis, compact=True,
                                   fp_errstate=False, refine=refine)

    def _solve_observed(self, injections: np.ndarray | list[complex], vb0: np.ndarray | None, basis: _Basis | None,
                        shunt_nodes_only: bool, compact: bool = False, refine: bool = True) -> BranchSolution:
        """`solve_observed`'s fixed point (dense mode), under the caller's floating-point error state.

        The same iteration as `solve` (load law, fixed-point image, chord steps) on the live branches in
        per-unit coordinates (see `_prepare_observed`), written with preallocated buffers to keep the number of
        numpy calls per iteration low (tens of branches: call overhead dominates).  The chord steps compensate
        the rotation of the branch voltages since the chord was built (see `_build_ochord`) and rebuild it
        when it stops contracting well; neither changes the fixed point.
        """
        if compact:
            if not self._obs_ready:
                self._prepare_observed()
            inj_s = injections
            big = self._big_src
            big_full = self._big_full_src
        else:
            full = np.asarray(injections)  # (node-indexed: an array; a compact list comes only with `compact`)
            s_nodes = self._s_nodes
            inj_s = full[s_nodes]
            if not shunt_nodes_only and np.count_nonzero(full) > np.count_nonzero(inj_s):
                new = self._outside_s[full[self._outside_s] != 0]
                self._set_injection_nodes(np.concatenate([self._s_nodes, new]))
                s_nodes = self._s_nodes
                inj_s = full[s_nodes]
            if not self._obs_ready:
                self._prepare_observed()
            if not self._all_live:
                inj_s = inj_s * self._en_s
            big = self._big
            big_full = self._big_full
        bas = self._basis
        o = self._o
        nb = o.k.size  # (live branches)
        ns = len(inj_s)
        u = np.empty(ns + nb, dtype=complex)  # [injections; comp']: r = big @ u is [x_lin + M' comp'; v_obs]
        u[:ns] = inj_s
        comp = u[ns:]
        if vb0 is None:
            x = np.zeros(nb, dtype=complex)
        elif basis is bas:
            x = vb0  # (never written in place)
        else:
            x = bas.from_volts(vb0 if basis is None else basis.to_volts(vb0))
        k, ynom = o.k, o.ynom
        vmin, vmax = o.vmin, o.vmax
        vlow, slope, c1 = o.vlow, o.slope, o.c1
        nzd = o.nzd
        by_min = self._low_by_min
        m, f, low, t, fx, dv, f_pq = self._buf
        r = None
        g = x
        residual = 0.0 if nb == 0 else math.inf
        converged = nb == 0
        chord = self._ochord
        rot, rot_c = self._rot
        self._rot_age += 1
        if self._rot_age > _ROT_REUSE:
            rot = None
        stepped = False
        built = False
        tol = self.tol
        it = 0
        for it in range(1, self.max_iter + 1):  # noqa: B007
            if converged:
                break
            # OpenDSS load laws (see _admittance_factor); below vminpu f = slope + c1 / max(m, vlow), which is
            # (vlow + slope (m - vlow)) / m above vlowpu and 1 (nominal Z) below
            np.abs(x, out=m)
            if _clip is not None:
                _clip(m, vmin, vmax, out=f)
            else:  # pragma: no cover - numpy without the clip ufunc
                np.maximum(m, vmin, out=f)
                np.minimum(f, vmax, out=f)
            np.multiply(f_pq, f_pq, out=f_pq)
            np.divide(1.0, f, out=f)
            if by_min:  # (on every branch: cheaper than testing for one below its vminpu)
                np.maximum(m, vlow, out=t)
                np.divide(c1, t, out=t)
                np.add(t, slope, out=t)
                np.minimum(f, t, out=f)
            else:
                np.less(m, vmin, out=low)
                if np.count_nonzero(low):
                    np.maximum(m, vlow, out=t)
                    np.divide(c1, t, out=t)
                    np.add(t, slope, out=t)
                    np.copyto(f, t, where=low)
            if nzd:  # (iterated constant-Z branches: law 1)
                f[nb - nzd:] = 1.0
            np.multiply(k, f, out=comp)  # comp' = (I - Y_nom V) / V_rated
            comp -= ynom
            comp *= x
            r = _dot(big, u)  # fixed-point image G(x) = x_lin + M' comp', then the observed voltages
            g = r[:nb]
            np.subtract(x, g, out=fx)
            np.abs(fx, out=dv)
            prev, residual = residual, float(_max(dv))
            if not math.isfinite(residual):
                break
            if residual < tol:
                converged = True
                break
            if chord is not None and residual < prev:
                if stepped and residual > _CHORD_REFRESH * prev and not built:
                    # the last chord step contracted poorly: Jacobian at the present iterate
                    built = True
                    fresh = self._build_ochord(x)  # (also stored as self._ochord)
                    if fresh is not None:
                        chord = fresh
                        rot = None
                if rot is None:
                    rot, rot_c = self._rotation(x, m)
                # chord (frozen-Jacobian Newton) step on F(x) = x - G(x): x -= R K R^-1 F
                np.multiply(fx, rot_c, out=fx)
                dx = _dot(chord, fx.view(np.float64)).view(np.complex128)
                dx *= rot
                x = x - dx
                stepped = True
                continue
            if chord is not None:  # not contracting: finish with the plain fixed point
                chord = None
                self._ochord = None
            x = g
            if (
                self._o_m_real is not None
                and self.use_chord
                and self._ochord is None
                and not built
                and residual < _CHORD_BUILD_PU
            ):
                built = True
                if self._build_ochord(x) is not None:
                    chord = self._ochord
                    rot = None
        if r is None:  # (no live load branches)
            r = _dot(big, u)
        v_obs = r[nb:]  # (the energised mask is folded into the observed rows)
        if self._obs_rep is not None:
            v_obs = v_obs[self._obs_rep]
        # (Σ v² is non-finite iff an element is, short of overflowing at ~1e154 V, itself a collapse; the
        # branch voltages are finite when converged: a non-finite one makes the residual non-finite)
        if converged and not cmath.isfinite(_dot(v_obs, v_obs)):
            converged = False
        sol = BranchSolution(v_obs, g, it, residual, converged, (big_full, u, None, comp, None), bas)
        if refine and converged and chord is not None and residual > _REFINE_ABOVE * tol:
            # G(x) is off the fixed point by M J (x - x*), a fixed fraction of the warm start's error: a
            # caller extrapolating warm starts from such solutions would feed that error back (and a cubic
            # extrapolation amplifies it), so it gets x - R K R^-1 F(x), accurate to the chord's error
            if rot is None:
                rot, rot_c = self._rotation(x, m)
            np.multiply(fx, rot_c, out=fx)
            dx = _dot(chord, fx.view(np.float64)).view(np.complex128)
            dx *= rot
            sol.x_ref = x - dx
        return sol

    def _rotation(self, vb: np.ndarray, m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per-branch rotation r of the per-unit branch voltages ``vb`` (magnitudes ``m``) since the chord was
        built, and conj(r).

        0 on branches dead then or now.  Kept for the next few solves (it drifts by ~Δf·2π·dt per step).
        """
        rot = vb * self._ochord_cu
        rot /= m + 1e-300  # (vb per unit, m = |vb|)
        pair = rot, rot.conjugate()
        self._rot = pair
        self._rot_age = 0
        return pair

    def _solve_sparse(
        self, injections: np.ndarray, en: np.ndarray | None, v0: np.ndarray | None,
        vb0: np.ndarray | None = None,
    ) -> SolveResult:
        """The same fixed point, back-substituting with the sparse LU each iteration (many load branches)."""
        n = self.n_nodes
        lu_solve = self._lu.solve  # type: ignore[attr-defined]
        ca, cb, inv_vr = self._c_a, self._c_b, self._c_inv_vr
        with np.errstate(all="ignore"):
            rhs0 = injections.astype(complex) if en is None else injections * en
            vp = np.zeros(n + 1, dtype=complex)
            if v0 is not None:
                vp[:n] = v0 if en is None else v0 * en
            vb = vp[ca] - vp[cb]
            if vb0 is not None:  # branch-voltage warm start (solve_observed)
                vb = vb0.copy()
                if en is not None:
                    en_pad = np.append(en, 0.0)
                    vb *= np.maximum(en_pad[ca], en_pad[cb])
            residual = math.inf
            converged = False
            it = 0
            v = vp[:n].copy()
            for it in range(1, self.max_iter + 1):  # noqa: B007
                comp = (self._c_k * self._admittance_factor(np.abs(vb) * inv_vr) - self._c_ynom) * vb
                v = lu_solve(rhs0 + self._c_inject @ comp) if comp.size else lu_solve(rhs0)
                vp[:n] = v
                vb_new = vp[ca] - vp[cb]
                residual = float(np.max(np.abs(vb_new - vb) * inv_vr)) if vb.size else 0.0
                vb = vb_new
                if not math.isfinite(residual):
                    break
                if residual < self.tol:
                    converged = True
                    break
            if en is not None:
                v = v * en
        if converged and not np.all(np.isfinite(v)):
            converged = False
        return SolveResult(v, it, residual, converged)


#: `GridSim` steps with `NetworkSolver.solve_observed` only while ``solve`` is this one (a subclass that
#: customises ``solve`` keeps being called for every step).
NetworkSolver.observed_solve_base = NetworkSolver.solve  # type: ignore[attr-defined]
#: ... and with `NetworkSolver.solve_observed_src` only while ``solve_observed`` is this one.
NetworkSolver.observed_src_base = NetworkSolver.solve_observed  # type: ignore[attr-defined]
