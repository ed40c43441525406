"""PIQP around the QP kernel (ohsn_common/mpc/qp.py): one solver per (horizon, slots) pattern.

The kernel writes triplets in a fixed order; here they become CSC matrices once, and every
later solve only permutes the new values into the same arrays. PIQP's `update` silently
corrupts its factorisation if the pattern changes, so the pattern is checked on every update.
"""

from __future__ import annotations

import numpy as np
import piqp
import scipy.sparse as sp

from ohsn_common.mpc.config import MpcConfig
from ohsn_common.mpc.qp import fill_qp, n_vars, nnz_counts
from ohsn_common.mpc.walls import fill_wall_rows, wall_counts


class PatternChangedError(RuntimeError):
    """An update would change the sparsity pattern PIQP was set up with."""


class _Csc:
    """A CSC matrix whose pattern is fixed; new triplet values are permuted into .data."""

    def __init__(self, rows: np.ndarray, cols: np.ndarray, vals: np.ndarray, shape) -> None:
        order = np.arange(1, rows.size + 1, dtype=float)
        probe = sp.csc_matrix((order, (rows, cols)), shape=shape)
        if probe.nnz != rows.size:
            raise ValueError("duplicate entries in QP pattern")
        probe.sort_indices()
        self.perm = (probe.data - 1).astype(np.int64)
        self.rows = rows.copy()
        self.cols = cols.copy()
        self.m = sp.csc_matrix(
            (vals[self.perm], probe.indices.copy(), probe.indptr.copy()), shape=shape
        )

    def set(self, rows: np.ndarray, cols: np.ndarray, vals: np.ndarray) -> sp.csc_matrix:
        # Bytes compared (same dtype and length by construction): 0.5 us against array_equal's 2.4
        if rows.tobytes() != self.rows.tobytes() or cols.tobytes() != self.cols.tobytes():
            raise PatternChangedError("QP sparsity pattern changed; rebuild the solver")
        self.m.data[:] = vals[self.perm]
        return self.m


class PiqpQp:
    """One PIQP sparse solver for one (h, n_slots, wall rows per stage) pattern, set up once,
    updated in place. With no wall rows it is exactly the people-only QP."""

    def __init__(self, h: int, n_slots: int, cfg: MpcConfig, n_walls: int = 0) -> None:
        self.h = h
        self.n_slots = n_slots
        self.n_walls = n_walls
        nv = n_vars(h, n_slots)
        nnz_p, nnz_a, nnz_g, rows_g = nnz_counts(h, n_slots)
        self.counts = (nnz_p, nnz_a, nnz_g, rows_g)
        wall_nnz, wall_r = wall_counts(h, n_walls)
        self.wall_counts = (nnz_g + wall_nnz, rows_g + wall_r)
        nnz_g, rows_g = self.wall_counts
        self.nv = nv
        self.p = (np.zeros(nnz_p, np.int64), np.zeros(nnz_p, np.int64), np.zeros(nnz_p))
        self.a = (np.zeros(nnz_a, np.int64), np.zeros(nnz_a, np.int64), np.zeros(nnz_a))
        self.g = (np.zeros(nnz_g, np.int64), np.zeros(nnz_g, np.int64), np.zeros(nnz_g))
        self.c = np.zeros(nv)
        self.b = np.zeros(3 * h)
        self.h_l = np.zeros(rows_g)
        self.h_u = np.zeros(rows_g)
        self.x_l = np.zeros(nv)
        self.x_u = np.zeros(nv)
        self.shapes = ((nv, nv), (3 * h, nv), (rows_g, nv))
        self.cfg = cfg
        self.solver: piqp.SparseSolver | None = None
        self._P: _Csc | None = None
        self._A: _Csc | None = None
        self._G: _Csc | None = None

    def fill(
        self,
        x0: np.ndarray,
        ref_x: np.ndarray,
        ref_u: np.ndarray,
        u_prev: np.ndarray,
        target: np.ndarray,
        w_target: np.ndarray,
        ped_traj: np.ndarray,
        ped_radius: np.ndarray,
        ped_coop: np.ndarray,
        lim: np.ndarray,
        w: np.ndarray,
        walls: np.ndarray | None = None,
    ) -> None:
        """Write this SQP iteration's QP into the buffers (arguments as for fill_qp; `walls`:
        the (h, n_walls, 5) wall rows of mpc/walls.py, needed when the pattern has them)."""
        # Contiguous, as in warm_up: numba compiles one kernel per array layout, and a
        # foresight plan's slice (the target) or a prediction's (the people) is not: the
        # second compile was a 2 s stall at the first real step, once per install, that cost a
        # realtime stack its first commands.
        target, ped_traj = np.ascontiguousarray(target), np.ascontiguousarray(ped_traj)
        counts = fill_qp(
            self.h, self.n_slots, x0, ref_x, ref_u, u_prev, target, w_target, ped_traj,
            ped_radius, ped_coop, lim, w, *self.p, self.c, *self.a, self.b, *self.g,
            self.h_l, self.h_u, self.x_l, self.x_u,
        )  # fmt: skip
        if tuple(counts) != self.counts:  # the kernel and nnz_counts() disagree: a bug, not input
            raise AssertionError(f"QP fill wrote {tuple(counts)}, layout expects {self.counts}")
        if self.n_walls:
            assert walls is not None and walls.shape == (self.h, self.n_walls, 5)
            wrote = fill_wall_rows(self.h, walls, *self.g, self.h_l, self.h_u, counts[2],
                                   counts[3])  # fmt: skip
            if (int(wrote[0]), int(wrote[1])) != self.wall_counts:
                raise AssertionError(f"wall rows wrote {wrote}, expected {self.wall_counts}")

    def solve(self) -> tuple[bool, np.ndarray, piqp.Status]:
        """Solve the filled QP; (ok, z, status). Sets the solver up on first use."""
        if self.solver is None:
            self._P = _Csc(*self.p, self.shapes[0])
            self._A = _Csc(*self.a, self.shapes[1])
            self._G = _Csc(*self.g, self.shapes[2])
            s = piqp.SparseSolver()
            s.settings.eps_abs = self.cfg.eps_abs
            s.settings.eps_rel = self.cfg.eps_rel
            s.settings.max_iter = self.cfg.max_iter
            s.settings.eps_duality_gap_abs = self.cfg.eps_gap
            s.settings.eps_duality_gap_rel = self.cfg.eps_gap
            s.settings.preconditioner_iter = self.cfg.preconditioner_iter
            s.settings.verbose = False
            s.setup(
                self._P.m, self.c, self._A.m, self.b, self._G.m,
                self.h_l, self.h_u, self.x_l, self.x_u,
            )  # fmt: skip
            self.solver = s
        # Every solve goes through update(), the first one too: PIQP's setup path
        # and update path differ in the last bits, and the same problem must give
        # the same answer whether or not the solver has solved others before.
        assert self._P is not None and self._A is not None and self._G is not None
        self.solver.update(
            P=self._P.set(*self.p), c=self.c, A=self._A.set(*self.a), b=self.b,
            G=self._G.set(*self.g), h_l=self.h_l, h_u=self.h_u, x_l=self.x_l, x_u=self.x_u,
        )  # fmt: skip
        status = self.solver.solve()
        z = np.asarray(self.solver.result.x)
        ok = status == piqp.PIQP_SOLVED and bool(np.all(np.isfinite(z)))
        return ok, z, status
