"""How a run fails: magnet-rail contact or Newton non-convergence, found in its histories.

Both integrators call :func:`first_failure` on what they computed; the run keeps everything
up to the step before the failure and carries the error (ContactError, ConvergenceError).
"""

from __future__ import annotations

import numpy as np

from ..errors import ContactError, ConvergenceError

__all__ = ["first_failure"]


def first_failure(model, h: np.ndarray, diag: np.ndarray | None, t: np.ndarray):
    """Index of the first step with contact or non-convergence, and the error (or None)."""
    hmin = model.params.magnet.contact_gap_m
    tol = model.params.simulation.unbalanced_tol
    bad_gap = np.any(~np.isfinite(h) | (h <= hmin), axis=0)
    bad_newton = (np.zeros(h.shape[1], bool) if diag is None
                  else ~np.isfinite(diag[1]) | (diag[1] > tol))
    bad = bad_gap | bad_newton
    if not bad.any():
        return None, None
    n = int(np.argmax(bad))
    if bad_gap[n]:
        k = int(np.nanargmin(np.where(np.isfinite(h[:, n]), h[:, n], -np.inf)))
        return n, ContactError(
            f"magnet-rail contact at t = {t[n]:.4f} s: magnet {k + 1} gap {h[k, n] * 1e3:.3f} mm "
            f"<= magnet.contact_gap_m = {hmin * 1e3:g} mm; the run stopped, results up to "
            f"t = {t[n - 1] if n else 0.0:.4f} s kept", float(t[n]), k + 1, float(h[k, n]))
    return n, ConvergenceError(
        f"Newton did not converge at step {n + 1} (t = {t[n]:.4f} s): scaled residual "
        f"{diag[1, n]:.3g} > simulation.unbalanced_tol = {tol:g} after "
        f"{int(diag[0, n])} iterations; results up to the previous step kept",
        n + 1, float(t[n]), float(diag[1, n]))
