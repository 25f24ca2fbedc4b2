"""Exact Hessians of block-separable NLPs, assembled from per-frame symbolic Hessians.

A trajectory NLP is a sum of small per-frame terms ``phi(z_k)`` where ``z_k`` gathers a few
columns of the decision variables. CasADi's automatic Hessian of such an MX graph takes many
directional sweeps through every frame; here the Hessian of ``phi`` is derived once in SX (a few
dozen variables) and evaluated for all frames with ``map``, then scattered into the global
upper-triangular Hessian with one sparse product. This gives the speed of a fully expanded SX
problem without its build time.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np
import scipy.sparse as sp


def triu_hessian_function(
    phi: ca.Function, n_wrt: int
) -> tuple[ca.Function, np.ndarray, np.ndarray]:
    """Upper-triangular Hessian of a scalar ``phi`` with respect to its first ``n_wrt`` inputs.

    Returns a function with the same inputs as ``phi`` giving the Hessian's nonzeros (column
    vector, column-major order) and their row and column indices in the stacked vector of the
    first ``n_wrt`` inputs (each flattened column-major).
    """
    sx = phi.sx_in()
    z = ca.vertcat(*[ca.vec(s) for s in sx[:n_wrt]])
    hess = ca.triu(ca.hessian(phi(*sx), z)[0])
    rows, cols = hess.sparsity().get_triplet()
    fn = ca.Function(f"{phi.name()}_hess", sx, [hess.nz[:]])
    return fn, np.asarray(rows, dtype=np.int64), np.asarray(cols, dtype=np.int64)


@dataclass
class BlockHessianAssembler:
    """Collects per-block Hessian nonzeros with their global indices and sums them."""

    n_x: int
    values: list[ca.MX] = field(default_factory=list)
    rows: list[np.ndarray] = field(default_factory=list)
    cols: list[np.ndarray] = field(default_factory=list)

    def add(self, values: ca.MX, rows: np.ndarray, cols: np.ndarray) -> None:
        """Add nonzeros ``values`` at global ``rows``, ``cols`` (row <= col; column-major)."""
        r, c = np.asarray(rows).ravel("F"), np.asarray(cols).ravel("F")
        if np.any(r > c):
            raise ValueError("block Hessian entries must be upper triangular in global indices")
        self.values.append(ca.vec(values))
        self.rows.append(r)
        self.cols.append(c)

    def assemble(self) -> ca.MX:
        """The global upper-triangular Hessian as a sparse MX."""
        rows = np.concatenate(self.rows)
        cols = np.concatenate(self.cols)
        keys = cols.astype(np.int64) * self.n_x + rows
        unique, where = np.unique(keys, return_inverse=True)
        scatter = sp.csc_matrix(
            (np.ones(keys.size), (where, np.arange(keys.size))), shape=(unique.size, keys.size)
        )
        # lists: CasADi converts numpy index arrays element by element, 20-30x slower
        pattern = ca.Sparsity(
            scatter.shape[0], scatter.shape[1], scatter.indptr.tolist(), scatter.indices.tolist()
        )
        scatter_dm = ca.DM(pattern, scatter.data.tolist())
        nz = ca.mtimes(scatter_dm, ca.vertcat(*self.values))
        u_rows, u_cols = unique % self.n_x, unique // self.n_x
        sparsity = ca.Sparsity.triplet(self.n_x, self.n_x, u_rows.tolist(), u_cols.tolist())
        # Sparsity.triplet orders nonzeros column-major, as ``unique`` (sorted by col, then row)
        return ca.MX(sparsity, nz)


def sparse_dm(rows: np.ndarray, cols: np.ndarray, values: np.ndarray, shape: tuple) -> ca.DM:
    """A numeric sparse CasADi matrix of the given triplets (none repeated).

    CasADi stores nonzeros column-major: the triplets are ordered through scipy, and passed as
    lists (CasADi converts numpy index arrays element by element, 20-30x slower).
    """
    csc = sp.csc_matrix((values, (rows, cols)), shape=shape)
    csc.sort_indices()
    pattern = ca.Sparsity(shape[0], shape[1], csc.indptr.tolist(), csc.indices.tolist())
    return ca.DM(pattern, csc.data.tolist())


def block_indices(
    local_rows: np.ndarray, local_cols: np.ndarray, index: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Global (row, col) of local Hessian entries for every block.

    ``index`` is ``(n_local, n_blocks)``: the global variable of each local variable per block.
    Returns arrays ``(nnz_local, n_blocks)`` matching the column-major ``vec`` of a mapped output.
    """
    return index[local_rows, :], index[local_cols, :]
