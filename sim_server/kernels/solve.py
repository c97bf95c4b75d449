"""The velocity solve of one assembled :class:`~sim_server.effects.base.Frame`, by each method the
engine offers (``run.solver``) — one place, so ``shearloop bench solver`` times what the engine runs.

* ``"cg"`` (default): PCG preconditioned by the block D-ILU(0) of :mod:`.dilu` over the coupled
  pairs, the particles in reverse Cuthill-McKee order of the pair graph (computed once per pair
  list; it makes the incomplete factor stronger and the sweeps cache-friendly), the coupled pairs'
  blocks copied in the factorisation's row order (read in sequence), its sweeps reading the
  pair blocks in mode form (:mod:`.dilu_modes`; 6 x 6 blocks, one thread); block Jacobi if a
  pivot is not positive definite. Between the passes of the stick/slip active set only the rows
  whose blocks changed, and their later neighbours, are factorised again
  (:func:`.dilu.refactor_rows`; ``similar``). Solves to a tolerance below :data:`DEFLATE_BELOW`
  are deflated by the particles' common translation (:func:`.dilu.translation_deflation`).
* ``"cg-jacobi"``: PCG preconditioned by block Jacobi (the engine's solver before issue 14).
* ``"ldl"``: exact sparse LDL^T (qdldl) over all listed pairs; its ordering and elimination tree
  are kept while the pair list is unchanged and only the numbers are refactorised each solve.
* ``"direct"``: scipy's sparse direct solve (SuperLU), factorised from scratch each time.

Each returns the solution (n * dof,) and an iteration count (1 for the direct solves).
"""
from __future__ import annotations

import numpy as np

from .blocks import block_inverse, pcg, to_csc
from .dilu import (changed_rows, changed_rows_listed, column_lists, dilu_factor, pair_rows, pcg_dilu, refactor_rows,
                   translation_deflation)
from .dilu_modes import MODE_RTOL, factor_modes, mode_blocks, pcg_modes, translation_deflation_modes
from .dilu_parts import factor_levels_all, pcg_dilu_levels, slab_levels

#: the methods, as the scene key ``run.solver`` names them
SOLVERS = ("cg", "cg-jacobi", "ldl", "direct")
#: the methods that stop at a tolerance (the others solve exactly)
ITERATIVE = ("cg", "cg-jacobi")
#: D-ILU PCG deflates the particles' common translation (:func:`.dilu.translation_deflation`) in
#: solves to a relative residual below this (the shipped 1e-6). Looser ones stop before that mode
#: shows and would only pay its set-up (measured: the active set's trials at 1e-2, 12 iterations
#: with and without; ``extruder-live`` at 1e-4, 13.0 against 13.7; docs/performance.md)
DEFLATE_BELOW = 1e-5


def pcg_jacobi(f, x: np.ndarray, tol: float, max_iter: int, dinv: np.ndarray | None = None) -> tuple[int, float]:
    """Block-Jacobi PCG on the coupled pairs of ``f`` in place from the initial guess ``x``;
    ``(iterations, relative residual)``, negative iterations when not converged (:func:`.blocks.pcg`)."""
    act = np.flatnonzero(f.coupled)  # only these pairs' blocks are in use
    dinv = np.empty_like(f.diag) if dinv is None else dinv
    block_inverse(f.diag, dinv)
    return pcg(f.diag, f.off[act], f.pi[act], f.pj[act], dinv, f.rhs, x, tol, max_iter)


def _same_pairs(cache, f) -> bool:
    """Whether ``f``'s pair list is the one ``cache`` (with ``_pi``, ``_pj``) was built for; if not,
    remember it."""
    same = (cache._pi is not None and cache._pi.shape == f.pi.shape
            and np.array_equal(cache._pi, f.pi) and np.array_equal(cache._pj, f.pj))
    if not same:
        cache._pi, cache._pj = f.pi.copy(), f.pj.copy()
    return same


class PcgDilu:
    """PCG with the D-ILU(0) preconditioner, in the reverse Cuthill-McKee order of the listed pairs'
    graph (kept while the pair list is unchanged; ``orderings`` counts them). ``order=False``
    keeps the particles' own order (for the benchmark). ``parts`` > 1 (with the particles'
    positions in ``f.pos``): the slab-level order of :mod:`.dilu_parts` (reverse Cuthill-McKee
    inside each range), whose factorisation and sweeps run ``parts`` ranges at once.
    ``deflate=False``: no deflation (for the benchmark). With 6 x 6 blocks and one range the
    sweeps read the pair blocks in mode form (:mod:`.dilu_modes`), unless ``modes=False`` (the
    dense scaled blocks of :mod:`.dilu`, for the benchmark) or a block is not of that form
    (``dense_blocks`` counts those factorisations). ``listed=False`` compares every block between
    passes even when the caller names the pairs that changed (for the tests)."""

    def __init__(self, order: bool = True, parts: int = 1, deflate: bool = True, modes: bool = True,
                 listed: bool = True):
        if parts < 1:
            raise ValueError(f"parts must be at least 1, got {parts}")
        self.parts = int(parts)
        self._bounds = None
        self._pi = self._pj = None
        self._perm = self._inv = None
        self.order = order
        self.deflate = deflate
        self._deflation = None  # the last system's deflation space (:func:`.dilu.translation_deflation`)
        self._system = None  # the last solve's ordered system and preconditioner
        self._pattern = None  # its coupled pairs and row lists, column lists once a pass needs them (refactor_rows)
        self._scratch = {}  # name -> array the factorisation refills (fresh arrays cost page faults)
        self.modes = modes
        self.listed = listed
        self.listed_updates = 0  # partial refactorisations that compared only the named pairs
        self._in_modes = False  # whether the last factorisation is in mode form
        self.orderings = 0
        self.fallbacks = 0  # solves where a pivot was not positive definite (block Jacobi used)
        self.dense_blocks = 0  # factorisations that found a block not in mode form

    def __getstate__(self) -> dict:
        """Pickled (engine checkpoints) without the scratch arrays and the last system: caches
        refilled by the next solve."""
        return {**self.__dict__, "_scratch": {}, "_system": None, "_pattern": None, "_deflation": None}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self.__dict__.setdefault("_scratch", {})  # checkpoints written before the scratch arrays
        self.__dict__.setdefault("deflate", True)
        self.__dict__.setdefault("_deflation", None)
        self.__dict__.setdefault("modes", True)
        self.__dict__.setdefault("_in_modes", False)
        self.__dict__.setdefault("dense_blocks", 0)
        self.__dict__.setdefault("listed", True)
        self.__dict__.setdefault("listed_updates", 0)

    def _ordering(self, f) -> None:
        if _same_pairs(self, f) and self._perm is not None:
            return
        n = f.diag.shape[0]
        if self.order:
            import scipy.sparse as sp
            from scipy.sparse.csgraph import reverse_cuthill_mckee

            g = sp.csr_matrix((np.ones(f.pi.size, np.int8), (f.pi, f.pj)), shape=(n, n))
            self._perm = np.asarray(reverse_cuthill_mckee(g + g.T, symmetric_mode=True), np.int64)
        else:
            self._perm = np.arange(n, dtype=np.int64)
        self._bounds = None
        pos = getattr(f, "pos", None)
        if self.parts > 1 and pos is not None and n >= 4 * self.parts:
            rank = np.empty(n, np.int64)
            rank[self._perm] = np.arange(n)
            self._perm, self._bounds, _ = slab_levels(pos[:, 0], f.box[0], f.pi, f.pj, f.sep[:, 0], rank,
                                                      self.parts)
        self._inv = np.empty(n, np.int64)
        self._inv[self._perm] = np.arange(n)
        self.orderings += 1

    def solve(self, f, x: np.ndarray, tol: float, max_iter: int, reuse: bool = False,
              similar: bool = False, changed: np.ndarray | None = None) -> tuple[int, float]:
        """Solve in place from the initial guess ``x``; as :func:`pcg_jacobi`. ``reuse``: ``f``
        holds the system of the last call unchanged (matrix and right-hand side), so its ordered
        copy and factorisation are reused (the refinement of a trial solve). ``similar``: ``f``
        holds the last call's pairs with some blocks changed (a pass of the stick/slip active set:
        the contacts that switched), so only the rows they touch are factorised again
        (:func:`.dilu.refactor_rows`); ``changed``, if given, lists the only pairs whose blocks can
        differ from the last call's (the others are not compared)."""
        if self._system is None or not (reuse or similar):
            self._system = self._factor(f)
            self._deflation = None
        elif similar and not reuse:
            self._system = self._update(f, changed)
            self._deflation = None
        if self._system is None:
            self.fallbacks += 1
            return pcg_jacobi(f, x, tol, max_iter)
        n, d = f.diag.shape[0], f.diag.shape[1]
        system, pre = self._system
        xp = x.reshape(n, d)[self._perm].ravel()
        if self.deflate and tol < DEFLATE_BELOW:
            if self._deflation is None:  # once per factorisation
                # pre: (lo_ptr, lo_col, chol, cinv, lhat, khat), in mode form (lo_ptr, lo_col, modes, chol,
                # cinv, khat), the levels' with (up_ptr, up_row, lup) after lo_col
                if self._in_modes:
                    self._deflation = translation_deflation_modes(*system[:4], *pre[:5])
                else:
                    lo_ptr, lo_col, chol, cinv, lhat = pre[:5] if self._bounds is None else (pre[0], pre[1], *pre[5:8])
                    self._deflation = translation_deflation(*system[:4], lo_ptr, lo_col, chol, cinv, lhat)
            deflation = self._deflation
        else:
            deflation = np.empty((xp.size, 0)), np.empty((xp.size, 0)), np.empty((0, 0))
        if self._bounds is not None:
            it, res = pcg_dilu_levels(*system[:4], *pre, self._bounds, self.parts, system[4], xp, tol, max_iter,
                                      *deflation)
        elif self._in_modes:
            it, res = pcg_modes(*system[:4], *pre, system[4], xp, tol, max_iter, *deflation)
        else:
            it, res = pcg_dilu(*system[:4], *pre, system[4], xp, tol, max_iter, *deflation)
        x.reshape(n, d)[self._perm] = xp.reshape(n, d)
        return it, res

    def _buffer(self, name: str, shape: tuple) -> np.ndarray:
        """A float64 array of ``shape`` kept between factorisations (its leading dimension grown by a
        quarter when too small); its contents are undefined."""
        buf = self._scratch.get(name)
        if buf is None or buf.shape[1:] != shape[1:] or buf.shape[0] < shape[0]:
            buf = self._scratch[name] = np.empty((shape[0] + shape[0] // 4,) + shape[1:])
        return buf[:shape[0]]

    def _factor(self, f):
        """The system in the solve's order ``(diag, off, pi, pj, rhs)`` and its preconditioner
        (the arguments :func:`pcg_dilu` or :func:`pcg_dilu_levels` take between the system and
        the right-hand side), or None when a pivot is not positive definite."""
        self._ordering(f)
        n, d = f.diag.shape[0], f.diag.shape[1]
        perm, inv = self._perm, self._inv
        act = np.flatnonzero(f.coupled)
        diag = np.take(f.diag, perm, axis=0, out=self._buffer("diag", f.diag.shape))
        pi, pj = inv[f.pi[act]], inv[f.pj[act]]
        lo_ptr, lo_col, lo_pair = pair_rows(pi, pj, n)
        sel, pi, pj = act[lo_pair], pi[lo_pair], pj[lo_pair]  # the pairs in row order
        lo_pair = np.arange(act.size)
        off = np.take(f.off, sel, axis=0, out=self._buffer("off", (act.size,) + f.off.shape[1:]))
        system = (diag, off, pi, pj, f.rhs.reshape(n, d)[perm].ravel())
        self._in_modes = False
        if self._bounds is not None:
            pre = factor_levels_all(diag, off, pi, pj, self._bounds, self.parts)
            return None if pre is None else (system, pre)
        chol, cinv, khat = (self._buffer(name, diag.shape) for name in ("chol", "cinv", "khat"))
        self._pattern = (act, sel, lo_pair, None)
        if self.modes and d == 6:
            modes = self._buffer("modes", (act.size, 8))
            rows = np.arange(n)
            if mode_blocks(off, pi, lo_ptr, f.sep, f.dist, sel, modes, rows, MODE_RTOL) < 0:
                if factor_modes(diag, off, pi, lo_ptr, lo_col, rows, chol, cinv, khat) >= 0:
                    return None
                self._in_modes = True
                return system, (lo_ptr, lo_col, modes, chol, cinv, khat)
            self.dense_blocks += 1
        lhat = self._buffer("lhat", off.shape)
        if dilu_factor(diag, off, pi, lo_ptr, lo_col, lo_pair, chol, cinv, lhat, khat) >= 0:
            return None
        return system, (lo_ptr, lo_col, chol, cinv, lhat, khat)

    def _update(self, f, changed: np.ndarray | None = None):
        """The last factorisation updated to ``f``'s blocks where they changed (the same pair list
        and coupled pairs; only the pairs ``changed`` compared, when given), as :meth:`_factor`
        returns it; a fresh one otherwise."""
        act = np.flatnonzero(f.coupled)
        pattern = self._pattern
        if (self._system is None or pattern is None or self._bounds is not None or not np.array_equal(act, pattern[0])
                or not (np.array_equal(self._pi, f.pi) and np.array_equal(self._pj, f.pj))):
            return self._factor(f)
        (diag, off, pi, pj, _), pre = self._system
        lo_ptr, lo_col = pre[:2]
        n, d = diag.shape[0], diag.shape[1]
        if pattern[3] is None:  # the first pass since the factorisation
            q_of = np.full(f.pi.shape[0], -1, np.int64)  # each listed pair's place in the ordered system
            q_of[pattern[1]] = np.arange(pattern[1].size)
            pattern = self._pattern = (*pattern[:3], (*column_lists(lo_ptr, lo_col, n), q_of))
        up_ptr, up_q, q_row, q_of = pattern[3]
        if changed is None or not self.listed:
            rows = changed_rows(f.diag, self._perm, f.off, pattern[1], diag, off, pi, pj, lo_col, q_row)
        else:
            rows = changed_rows_listed(f.diag, f.off, f.pi, f.pj, np.asarray(changed, np.int64), self._perm,
                                       self._inv, q_of, diag, off, lo_col, q_row)
            self.listed_updates += 1
        if self._in_modes:
            modes, chol, cinv, khat = pre[2:]
            if (mode_blocks(off, pi, lo_ptr, f.sep, f.dist, pattern[1], modes, rows, MODE_RTOL) >= 0
                    or factor_modes(diag, off, pi, lo_ptr, lo_col, rows, chol, cinv, khat) >= 0):
                return self._factor(f)
        else:
            chol, cinv, lhat, khat = pre[2:]
            if refactor_rows(diag, off, pi, lo_ptr, lo_col, pattern[2], up_ptr, up_q, q_row, rows, chol, cinv,
                             lhat, khat) >= 0:
                return self._factor(f)
        return (diag, off, pi, pj, f.rhs.reshape(n, d)[self._perm].ravel()), pre


def direct_solve(f) -> np.ndarray:
    """scipy's sparse direct solve of the whole system (SuperLU, fresh factorisation)."""
    from scipy.sparse.linalg import spsolve

    return spsolve(to_csc(f.diag, f.off, f.pi, f.pj), f.rhs)


class ReusedLDL:
    """Sparse LDL^T (qdldl) of the system over all listed pairs, whose fill-reducing ordering and
    symbolic factorisation are computed once per pair list; each solve refills the numbers and
    refactorises (``qdldl.Solver.update``). ``analyses`` counts the symbolic analyses."""

    def __init__(self):
        self._pi = self._pj = None
        self._solver = None
        self._perm = self._indices = self._indptr = None
        self.analyses = 0

    def _upper(self, f):
        """The upper triangle of the system as CSC, with the pattern cached per pair list."""
        import scipy.sparse as sp

        vals = np.concatenate([f.diag.ravel(), f.off.ravel()])
        same = _same_pairs(self, f) and self._perm is not None
        if not same:
            # tag each entry with 1 + its index in ``vals`` (both copies of an off block share it)
            tag = np.arange(1, vals.shape[0] + 1, dtype=np.float64)
            nd = f.diag.size
            tag = to_csc(tag[:nd].reshape(f.diag.shape), tag[nd:].reshape(f.off.shape), f.pi, f.pj)
            upper = sp.triu(tag, format="csc")
            upper.sort_indices()
            self._perm = upper.data.astype(np.int64) - 1
            self._indices, self._indptr = upper.indices.copy(), upper.indptr.copy()
            self._solver = None
        return same, sp.csc_matrix((vals[self._perm], self._indices, self._indptr), shape=(f.rhs.size,) * 2)

    def solve(self, f) -> np.ndarray:
        import qdldl

        same, upper = self._upper(f)
        if same and self._solver is not None:
            self._solver.update(upper, upper=True)
        else:
            self._solver = qdldl.Solver(upper, upper=True)
            self.analyses += 1
        return self._solver.solve(f.rhs)
