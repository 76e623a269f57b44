"""The statistics of a fit from its Gauss-Newton Jacobian: standard errors, 95 % intervals, correlations.

With residuals r = (model - data) / noise and Jacobian J at the optimum (with respect to all the
unknowns), the covariance of the estimates is (J^T J)^-1 (the noise levels already divide the
residuals; where a level was estimated from the residuals, that estimate). The parameters' block of
it gives their standard errors (through d value / d theta of the scaled space), 95 % Wald intervals
(+- 1.96 standard errors) and the correlation matrix; the initial states are nuisance unknowns,
marginalised by taking the block. A warning is raised where two parameters correlate above 0.99 or
where the parameters' information matrix (column-scaled) is near singular.
"""

from __future__ import annotations

import numpy as np

__all__ = ["parameter_statistics", "Z95", "MAX_CORRELATION", "MAX_CONDITION"]

Z95 = 1.959963984540054
MAX_CORRELATION = 0.99
MAX_CONDITION = 1e10


def parameter_statistics(J: np.ndarray, n_params: int, dvalue_dtheta: np.ndarray, free: tuple[str, ...]):
    """(std errors (P,), correlation (P, P), warnings) of the first `n_params` unknowns of J's columns.

    Columns of J that are zero (fixed components, padding) must have been removed.
    """
    J = np.asarray(J, np.float64)
    norms = np.linalg.norm(J, axis=0)
    norms = np.where(norms > 0, norms, 1.0)
    Js = J / norms
    info = Js.T @ Js
    cov_s = np.linalg.pinv(info, rcond=1e-14, hermitian=True)
    cov = cov_s / np.outer(norms, norms)
    cov_p = cov[:n_params, :n_params]
    se_theta = np.sqrt(np.maximum(np.diag(cov_p), 0.0))
    se = np.abs(dvalue_dtheta) * se_theta
    d = np.where(se_theta > 0, se_theta, 1.0)
    corr = cov_p / np.outer(d, d)
    warnings = []
    for i in range(n_params):
        for j in range(i + 1, n_params):
            if abs(corr[i, j]) > MAX_CORRELATION:
                warnings.append(f"{free[i]} and {free[j]} correlate at {corr[i, j]:+.4f} (above "
                                f"{MAX_CORRELATION}): the records cannot separate them")
    # The parameters' own information after the initial states are marginalised: inverse of their block.
    marg = np.linalg.pinv(cov_s[:n_params, :n_params], rcond=1e-14, hermitian=True)
    eig = np.linalg.eigvalsh(marg) if n_params else np.ones(1)
    eig_all = np.linalg.eigvalsh(info)
    cond = float(eig.max() / eig.min()) if eig.min() > 0 else float("inf")
    cond_all = float(eig_all.max() / eig_all.min()) if eig_all.min() > 0 else float("inf")
    if cond > MAX_CONDITION:
        warnings.append(f"the parameters' information matrix is near singular (condition number {cond:.3g} > "
                        f"{MAX_CONDITION:g}): some combination of {', '.join(free)} is not determined")
    elif cond_all > 1e3 * MAX_CONDITION:
        warnings.append(f"the information matrix of all unknowns is near singular (condition number "
                        f"{cond_all:.3g}): an initial state is poorly determined")
    return se, corr, warnings, cond
