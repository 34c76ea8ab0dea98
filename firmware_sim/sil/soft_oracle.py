"""OSQP on the generated solver's soft formulation: the right answer when the hard QP is infeasible.

The generated solver keeps the input rows hard and puts an exact ℓ1 penalty w·dist(ΓU, [l, u]) on
the state rows (w = the folder's SOFT_WEIGHT).  With one slack per state row, s ≥ dist, that is
the QP over (U, s):

    min ½UᵀPU + qᵀU + w·1ᵀs   s.t.   l_u ≤ U ≤ u_u,   ΓU + s ≥ l_x,   ΓU − s ≤ u_x,   s ≥ 0,

solved here by OSQP to 1e-10 with polishing, an answer taken only when the polish succeeded
(at most 20,000 iterations: with w ~ 1e6 OSQP often does not converge, and the sample is then
reported as not compared) (an independent solver on an independently written
formulation; `mpcgen check` compares the C with it on the samples whose hard QP is infeasible).
"""
from __future__ import annotations

import numpy as np
import osqp
import scipy.sparse as sp

from codegen.condense import CondensedQP
from codegen.osqp_quiet import quiet_stdout


class SoftOsqpOracle:
    def __init__(self, qp: CondensedQP, soft_weight: float, eps: float = 1e-10):
        self.qp = qp
        self.w = float(soft_weight)
        n, mx = qp.prob.n, qp.prob.nx * qp.prob.horizon
        G = sp.csc_matrix(qp.Gamma)
        I_s = sp.eye(mx, format="csc")
        self.A = sp.vstack([sp.hstack([sp.eye(n), sp.csc_matrix((n, mx))]),
                            sp.hstack([G, I_s]), sp.hstack([G, -I_s]),
                            sp.hstack([sp.csc_matrix((mx, n)), I_s])], format="csc")
        P = sp.block_diag([sp.csc_matrix(np.triu(qp.P)), sp.csc_matrix((mx, mx))], format="csc")
        q, l, u = self._vectors(np.zeros(qp.prob.nx), np.zeros((qp.prob.horizon, qp.prob.nx)))
        self.solver = osqp.OSQP()
        with quiet_stdout():
            self.solver.setup(P, q, self.A, l, u, eps_abs=eps, eps_rel=eps, polishing=True, max_iter=20000,
                              verbose=False, polish_refine_iter=10)

    def _vectors(self, x0_dev, ref_dev):
        q, l, u = self.qp.vectors(x0_dev, ref_dev)
        n, mx = self.qp.prob.n, self.qp.prob.nx * self.qp.prob.horizon
        inf = np.full(mx, np.inf)
        q_s = np.concatenate([q, np.full(mx, self.w)])
        lo = np.concatenate([l[:n], l[n:], -inf, np.zeros(mx)])
        hi = np.concatenate([u[:n], inf, u[n:], inf])
        return q_s, lo, hi

    def solve(self, x0_dev: np.ndarray, ref_dev: np.ndarray) -> tuple[np.ndarray | None, str]:
        """(U deviation H×nu or None, OSQP's status) of the soft QP."""
        q, l, u = self._vectors(x0_dev, ref_dev)
        self.solver.update(q=q, l=l, u=u)
        with quiet_stdout():
            res = self.solver.solve(raise_error=False)
        if res.info.status != "solved" or res.x is None or not np.all(np.isfinite(res.x)):
            return None, res.info.status
        if res.info.status_polish != 1:       # ADMM residuals alone do not pin U on this QP: the
            return None, "unpolished"         # polished active-set solve does, or no comparison
        return res.x[:self.qp.prob.n].reshape(self.qp.prob.horizon, self.qp.prob.nu), res.info.status
