"""Batched products of the LQ structure (leading axis b: one QP per row), shared by the ADMM
twin (codegen.admm_batch) and the polish (codegen.polish)."""
from __future__ import annotations

import numpy as np


def mv(M, v):
    """Batched matrix-vector product: M (b, i, j), v (b, j) -> (b, i)."""
    return np.einsum("bij,bj->bi", M, v)


def mtv(M, v):
    """Batched M'v: M (b, i, j), v (b, i) -> (b, j)."""
    return np.einsum("bij,bi->bj", M, v)


def gamma_transpose_b(A, B, v):
    """Γᵀ v for a batch: v (b, H, nx) -> (b, H, nu), by the adjoint recursion."""
    H = v.shape[1]
    out = np.empty(v.shape[:2] + (B.shape[1],))
    lam = v[:, H - 1].copy()
    for k in range(H - 1, -1, -1):
        out[:, k] = lam @ B
        if k > 0:
            lam = v[:, k - 1] + lam @ A
    return out


def gamma_times_b(A, B, U):
    """Γ U for a batch: the predicted state deviations of U (b, H, nu) from x_0 = 0."""
    X = np.empty(U.shape[:2] + (A.shape[0],))
    x = np.zeros((U.shape[0], A.shape[0]))
    for k in range(U.shape[1]):
        x = x @ A.T + U[:, k] @ B.T
        X[:, k] = x
    return X
