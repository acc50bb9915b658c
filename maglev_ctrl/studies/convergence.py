"""How many girder modes per span a verdict needs: the modal convergence study.

For each number of modes per span: the tuned loop over a girder at standstill (the largest
real part over the vehicle-coupled modes, under the paper's mass-proportional damping and
under 2 % modal damping), the margins on the rigid approach, and the responses the paper's
figures show (car-body a_v,max, Fig. 6; departure girder a_max, Fig. 7) at a few speeds with
a step fine enough for the highest mode. ``docs/model.md`` section 9 reports the numbers.
"""

from __future__ import annotations

from ..design.linearise import linearize
from ..design.loop import Loop
from ..design.margins import margins
from ..design.over_girder import over_girder
from ..physics import parameters as prm
from ..physics.model import Model
from ..solvers.simulate import simulate

__all__ = ["modal_convergence_study"]


def _row(params: prm.Parameters, n: int, gains: dict, speeds, dt: float) -> dict:
    P = params.replace(**{"guideway.modes_per_span": n})
    modal = P.replace(**{"guideway.damping_model": "modal", "guideway.modal_damping_ratio": (0.02,)})
    m = Model(P)
    row = dict(modes_per_span=n, highest_mode_hz=float(m.omega_modes[-1] / 6.283185307179586))
    for name, q in (("mass", P), ("modal_2pct", modal)):
        pts = over_girder(Model(q), gains, speeds_kmh=(0.0,), positions=9)
        w = max(pts, key=lambda p: p.max_real_eig)
        row[f"girder_max_real_{name}"] = w.max_real_eig
        row[f"girder_mode_hz_{name}"] = w.mode.frequency_hz
    mg = margins(linearize(m, 0.0, "approach"), Loop(), gains["kp"], gains["ki"])
    row.update(approach_gm_lower=mg.gm_lower, approach_gm_upper=mg.gm_upper,
               approach_pm_deg=mg.pm_deg)
    for v in speeds:
        s = simulate(m, float(v), aero=True, dt=dt, record=False).summary
        row[f"a_v_max_{v:g}"] = s.a_v_max if s.status == "ok" else None
        row[f"a_mid_max_{v:g}"] = s.a_mid_max_departure if s.status == "ok" else None
        row[f"status_{v:g}"] = s.status
    return row


def modal_convergence_study(params: prm.Parameters, *, modes=(2, 3, 4, 5, 6, 7),
                            speeds_kmh=(300.0, 500.0, 700.0), dt: float = 6.25e-5,
                            progress=None) -> list[dict]:
    """One row per modes-per-span count (see the module docstring); gains from
    ``params.controller``; responses at ``speeds_kmh`` (aero on) with step ``dt`` (s)."""
    from ..physics.model import require_one_gain_set

    c = params.controller
    require_one_gain_set(c, "the modal convergence study")
    gains = dict(kp=c.kp, ki=c.ki, kd=c.kd)
    rows = []
    for n in modes:
        if progress:
            progress(f"{n} modes per span")
        rows.append(_row(params, n, gains, speeds_kmh, dt))
    return rows
