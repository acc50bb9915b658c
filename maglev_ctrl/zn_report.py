"""The tuning sheet: linearise, find the ultimate point, apply the rule, verify, and report.

:func:`tune` runs the whole workflow of the "Tune" issue on one parameter set and returns a
:class:`Tuning`; :func:`write` puts ``zn.json``, ``zn_report.md`` and its PNG figures in a
folder (written to a temporary folder first, then moved: nothing half-written).
:func:`paper_comparison` reproduces what the paper's own equations give for Table 3.
"""

from __future__ import annotations

import json
import math
import shutil
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import control
import numpy as np

from . import parameters as prm
from .errors import MaglevError
from .linearise import LinearPlant, close_loop, linearize
from .model import Model
from .tune import (RULES, Loop, Margins, UltimatePoint, apply_rule, closed_loop_eigenvalues,
                   margins, ultimate_point)

__all__ = ["Tuning", "tune", "write", "paper_comparison", "step_responses"]


@dataclass
class Tuning:
    params: prm.Parameters
    plant: LinearPlant
    loop: Loop
    ultimate: UltimatePoint
    rule: str
    gains: dict | None
    margins: Margins | None
    closed_loop_eigs: np.ndarray | None
    nonlinear: dict | None
    paper: list = field(default_factory=list)
    responses: dict | None = None
    other_points: list = field(default_factory=list)

    def tuned_params(self) -> prm.Parameters:
        """The parameters with the tuned gains (for ``--write-params``)."""
        if not self.gains:
            raise MaglevError("no gains to write: " + self.ultimate.reason)
        return self.params.replace(**{"controller.kp": self.gains["kp"],
                                      "controller.ki": self.gains["ki"],
                                      "controller.kd": self.gains["kd"]})

    def to_json(self) -> dict:
        up = self.ultimate
        return dict(
            loop=self.loop.name,
            swept_gain=(("Kp (Ki = Kd = 0)" if self.loop.swept == "kp" else
                         f"{self.loop.swept} (others at {self.loop.base})") + " on "
                        + ("all magnets" if self.loop.channels is None
                           else f"magnets {[c + 1 for c in self.loop.channels]}")),
            operating_point=dict(speed_kmh=self.plant.speed_kmh, at=self.plant.at,
                                 aero=self.plant.aero),
            crossings=[c.to_json() for c in up.crossings],
            stable_windows=[[w[0], w[1] if math.isfinite(w[1]) else None] for w in up.windows],
            design_window=None if up.window is None else
            [up.window[0], up.window[1] if math.isfinite(up.window[1]) else None],
            applicable=up.applicable, reason=up.reason, K_cr=up.K_cr, T_cr=up.T_cr,
            omega_cr=up.omega_cr, rule=self.rule,
            Kp=None if not self.gains else self.gains["kp"],
            Ki=None if not self.gains else self.gains["ki"],
            Kd=None if not self.gains else self.gains["kd"],
            units=dict(K_cr="V m/A", Kp="V m/A", Ki="V m/(A s)", Kd="V m s/A", T_cr="s"),
            closed_loop_max_real_eig=None if self.closed_loop_eigs is None
            else float(self.closed_loop_eigs.real.max()),
            margins=None if self.margins is None else self.margins.to_json(),
            margins_other_operating_points=self.other_points,
            nonlinear_check=self.nonlinear,
            paper_comparison=self.paper,
            assumptions=assumptions(self.params, self.plant),
        )


def assumptions(params: prm.Parameters, plant: LinearPlant) -> list[str]:
    c = params.controller
    out = [
        f"linearised about the trimmed equilibrium at {plant.speed_kmh:g} km/h on the "
        f"{'rigid approach' if plant.at == 'approach' else 'midspan of a girder (mode shapes frozen there)'}"
        f", aero {'on' if plant.aero else 'off'}",
        f"loop delay {c.loop_delay_s * 1e3:g} ms as a Pade approximant of order {c.pade_order}"
        if c.loop_delay_s > 0 else "no loop delay (the paper's assumption 4)",
        f"flux reference with gap feedback g_h = {c.gap_gain:g} A/m per m, g_d = "
        f"{c.gap_rate_gain:g} A s/m per m inside the plant (physics-notes s.3)",
        "decentralised controller: the same PI(D) on every magnet; the ultimate-gain sweep "
        "changes Kp on the swept channels with Ki = Kd = 0",
        "phase and delay margins are common to all channels (characteristic loci of L = -C P)",
        "the positive loop sign of eq 7 (V = V0 + Kp e + ...) is taken into account: "
        "L = -C P, critical point -1",
    ]
    out.append(f"a derivative term (PID rules only) is filtered, Kd s / (1 + T_f s), T_f = "
               f"{c.derivative_filter_s:g} s, in the linear loop and the nonlinear model alike")
    if params.simulation.paper_literal:
        out.append("paper_literal: eq 8 gap sign, aero on the frame, no girder deflection in the gap")
    return out


def step_responses(plant: LinearPlant, loop: Loop, gains: dict, tf: float, t_end: float = 1.0):
    """Linear closed-loop responses of the mean gap (m): a 1 % step of the flux reference
    on every magnet, and a step force of 5 % of the weight on the levitation frame."""
    ctrl = loop.controller(plant.K, gains["kp"], gains["ki"], gains["kd"], tf)
    Acl = close_loop(plant, ctrl)
    n, K = plant.A.shape[0], plant.K
    nc = Acl.shape[0] - n
    Bc, Dc = np.asarray(ctrl.B), np.asarray(ctrl.D)
    gamma0 = plant.trim["y"][:K].mean()
    b_ref = np.concatenate([plant.B @ Dc @ np.ones(K), Bc @ np.ones(K)]) * 0.01 * gamma0
    M_frame = plant.info["frame_mass_kg"]
    weight = plant.info["weight_N"]
    b_dist = np.zeros(n + nc)
    n2 = len(plant.trim["q"])
    b_dist[n2] = 0.05 * weight / M_frame
    Ch = np.concatenate([plant.C[K:].mean(axis=0), np.zeros(nc)])[None, :]
    t = np.linspace(0, t_end, 2001)
    out = {}
    for name, b in (("reference", b_ref), ("disturbance", b_dist)):
        sys = control.ss(Acl, b[:, None], Ch, np.zeros((1, 1)))
        r = control.step_response(sys, T=t)
        out[name] = (np.asarray(r.time), np.asarray(r.outputs).ravel())
    return out


def tune(params: prm.Parameters, rule: str = "zn-pi", speed_kmh: float = 0.0,
         at: str = "approach", loop: Loop | None = None, check_speed_kmh: float | None = 300.0,
         check_aero: bool = True, window_containing: float | None = None,
         with_paper: bool = True, progress=None) -> Tuning:
    """The whole tuning workflow (see module docstring); ``check_speed_kmh=None`` skips the
    nonlinear run."""
    if rule not in RULES:
        raise MaglevError(f"--rule = {rule!r} does not exist: choose one of {', '.join(RULES)}")
    step = progress or (lambda msg: None)
    loop = loop or Loop()
    model = Model(params)
    step("linearising")
    plant = linearize(model, speed_kmh, at)
    plant.info["frame_mass_kg"] = float(model.mass_vehicle[0])
    plant.info["weight_N"] = float(model.weight_N)
    step("sweeping the proportional gain")
    up = ultimate_point(plant, loop, window_containing=window_containing)
    tf = params.controller.derivative_filter_s
    gains = mg = eigs = nl = resp = None
    if up.applicable:
        gains = apply_rule(rule, up.K_cr, up.T_cr)
        eigs = closed_loop_eigenvalues(plant, loop, gains["kp"], gains["ki"], gains["kd"], tf)
        step("margins")
        mg = margins(plant, loop, gains["kp"], gains["ki"], gains["kd"], tf)
        resp = step_responses(plant, loop, gains, tf)
        step("margins at other operating points")
        others = margins_elsewhere(model, loop, gains, tf, plant)
        if check_speed_kmh is not None:
            step(f"nonlinear check at {check_speed_kmh:g} km/h")
            # a PID's derivative filter is a state of the nonlinear model only when kd > 0
            check_model = (model if not gains["kd"] or model.layout.derivative
                           else Model(params.replace(**{"controller.kd": gains["kd"]})))
            nl = nonlinear_check(check_model, gains, check_speed_kmh, check_aero)
    tuning = Tuning(params, plant, loop, up, rule, gains, mg, eigs, nl, responses=resp,
                    other_points=others if up.applicable else [])
    if with_paper:
        step("the paper's equations side by side")
        tuning.paper = paper_comparison(params, tuning)
    return tuning


OTHER_POINTS = ((0.0, "approach", False), (0.0, "midspan", False), (300.0, "approach", True),
                (300.0, "midspan", True), (700.0, "approach", True), (700.0, "midspan", True))


def margins_elsewhere(model: Model, loop: Loop, gains: dict, tf: float,
                      plant: LinearPlant) -> list[dict]:
    """The tuned loop's margins at the operating points it will meet: standstill, 300 and
    700 km/h (aero on), on the rigid approach and centred on a girder. Points equal to the
    tuning point or without a trim are skipped / reported as such."""
    rows = []
    for v, at, aero in OTHER_POINTS:
        if v == plant.speed_kmh and at == plant.at and (aero == plant.aero or v == 0.0):
            continue                       # the tuning point itself (no aero load at rest)
        row = dict(speed_kmh=v, at=at, aero=aero)
        try:
            pl = linearize(model, v, at, aero=aero)
        except MaglevError as exc:
            row["error"] = str(exc)
            rows.append(row)
            continue
        row.update(margins(pl, loop, gains["kp"], gains["ki"], gains["kd"], tf).to_json())
        rows.append(row)
    return rows


def nonlinear_check(model: Model, gains: dict, speed_kmh: float, aero: bool) -> dict:
    """A closed-loop run of the nonlinear model with the tuned gains over the guideway.

    Passes when it completes and every gap stays within [0.5 h0, 1.5 h0].
    """
    from .integrate import simulate

    run = simulate(model, speed_kmh, aero=aero, gains=gains)
    h0 = model.params.magnet.nominal_gap_m
    s = run.summary
    passed = (run.error is None and 0.5 * h0 <= s["gap_min"] and s["gap_max"] <= 1.5 * h0)
    return dict(speed_kmh=speed_kmh, aero=aero, gap_min=s["gap_min"], gap_max=s["gap_max"],
                a_v_max=s["a_v_max"], bounds_m=[0.5 * h0, 1.5 * h0], passed=bool(passed),
                status=s["status"], message=s["message"],
                trace=dict(time=run.dataset.time.values, gap=run.dataset.gap.values))


def paper_comparison(params: prm.Parameters, design: Tuning | None = None) -> list[dict]:
    """What the paper's Table 3 gains (Kp 0.043, Ki 0.34) and its K_cr = 0.095, T_cr = 0.15 s
    look like in (a) the printed equations, (b) the physically consistent model with the
    paper's flux-only law, (c) this design."""
    rows = []
    base = dict(**{"controller.gap_gain": 0.0, "controller.gap_rate_gain": 0.0,
                   "controller.kp": 0.043, "controller.ki": 0.34, "controller.kd": 0.0})
    cases = [
        ("paper's printed equations (paper_literal, flux PI only, no loop delay)",
         dict(base, **{"simulation.paper_literal": True, "controller.loop_delay_s": 0.0})),
        ("physical signs, flux PI only (g_h = g_d = 0), no loop delay",
         dict(base, **{"controller.loop_delay_s": 0.0})),
        ("physical signs, flux PI only (g_h = g_d = 0), with the loop delay", dict(base)),
    ]
    for name, over in cases:
        p = params.replace(**over)
        plant = linearize(Model(p), 0.0, "approach", aero=False)
        up = ultimate_point(plant)
        ev = closed_loop_eigenvalues(plant, Loop(), 0.043, 0.34)
        near0 = ev[np.abs(ev) < 1e-6]
        rows.append(dict(
            case=name, crossings=[c.to_json() for c in up.crossings],
            stable_windows=[[w[0], w[1] if math.isfinite(w[1]) else None] for w in up.windows],
            K_cr=up.K_cr, T_cr=up.T_cr, applicable=up.applicable, reason=up.reason,
            table3_max_real_eig=float(ev.real.max()),
            table3_stable=bool(ev.real.max() < -1e-7),
            neutral_pole_at_zero=bool(len(near0) > 0)))
    if design is not None and design.gains:
        rows.append(dict(
            case="this design (gap feedback + loop delay), " + design.rule,
            crossings=[c.to_json() for c in design.ultimate.crossings],
            stable_windows=[[w[0], w[1] if math.isfinite(w[1]) else None]
                            for w in design.ultimate.windows],
            K_cr=design.ultimate.K_cr, T_cr=design.ultimate.T_cr, applicable=True,
            table3_max_real_eig=float(closed_loop_eigenvalues(design.plant, design.loop, 0.043,
                                                              0.34).real.max()),
            table3_stable=False, reason=design.ultimate.reason))
        rows[-1]["table3_stable"] = rows[-1]["table3_max_real_eig"] < -1e-7
    return rows


# ---- writing ---------------------------------------------------------------------------------

def _figures(t: Tuning, folder: Path) -> list[str]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = []
    up = t.ultimate
    # root locus: eigenvalues over the P sweep, crossings marked
    fig, ax = plt.subplots(figsize=(7, 5))
    ks = up.sweep["gains"]
    sel = np.linspace(0, len(ks) - 1, min(len(ks), 600)).astype(int)
    pts = np.concatenate([up.sweep["eigenvalues"][i] for i in sel])
    kk = np.concatenate([np.full(len(up.sweep["eigenvalues"][i]), ks[i]) for i in sel])
    sc = ax.scatter(pts.real, pts.imag, c=np.log10(kk), s=2, cmap="viridis")
    for c in up.crossings:
        ax.plot([0, 0], [c.omega, -c.omega], "rx", ms=9)
        ax.annotate(f"{c.gain:.3g} ({c.kind[:5]}.)", (0, c.omega), fontsize=7,
                    xytext=(5, 5), textcoords="offset points")
    ax.axvline(0, color="k", lw=0.5)
    ax.set_xlim(-60, 30)
    ax.set_ylim(-1200, 1200)
    ax.set_xlabel("Re s (1/s)")
    ax.set_ylabel("Im s (rad/s)")
    ax.set_title("Closed-loop eigenvalues over the Kp sweep (x: axis crossings)")
    fig.colorbar(sc, label="log10 Kp (V m/A)")
    fig.tight_layout()
    fig.savefig(folder / "root_locus.png", dpi=120)
    plt.close(fig)
    names.append("root_locus.png")
    if t.margins is None:
        return names
    m = t.margins
    # Bode of the characteristic loci of L = -C P
    fig, (a1, a2) = plt.subplots(2, 1, sharex=True, figsize=(7, 6))
    mag = np.sort(np.abs(m.loci), axis=1)
    a1.loglog(m.omega / (2 * np.pi), mag, lw=0.8)
    a1.axhline(1, color="k", lw=0.5)
    a1.set_ylabel("|l_i(jw)|")
    ph = np.degrees(np.angle(m.loci))
    a2.semilogx(m.omega / (2 * np.pi), ph, ".", ms=1)
    a2.axhline(-180, color="r", lw=0.5)
    a2.axhline(180, color="r", lw=0.5)
    a2.set_ylabel("arg l_i (deg)")
    a2.set_xlabel("frequency (Hz)")
    a1.set_title("Bode: characteristic loci of the return ratio L = -C P (tuned gains)")
    fig.tight_layout()
    fig.savefig(folder / "bode.png", dpi=120)
    plt.close(fig)
    names.append("bode.png")
    # Nyquist of the loci with the critical point
    fig, ax = plt.subplots(figsize=(6, 6))
    for j in range(m.loci.shape[1]):
        lj = m.loci[:, j]
        ax.plot(lj.real, lj.imag, ".", ms=1)
    ax.plot([-1], [0], "r+", ms=14, mew=2, label="critical point -1")
    th = np.linspace(0, 2 * np.pi, 200)
    ax.plot(np.cos(th), np.sin(th), "k:", lw=0.5)
    ax.set_xlim(-4, 2)
    ax.set_ylim(-3, 3)
    ax.set_aspect("equal")
    ax.set_xlabel("Re L")
    ax.set_ylabel("Im L")
    ax.legend()
    ax.set_title("Nyquist: characteristic loci of L(jw), w > 0")
    fig.tight_layout()
    fig.savefig(folder / "nyquist.png", dpi=120)
    plt.close(fig)
    names.append("nyquist.png")
    # step and disturbance responses
    if t.responses:
        fig, axs = plt.subplots(1, 2, figsize=(10, 4))
        for ax, (key, title) in zip(axs, (("reference", "1 % step of the flux reference"),
                                          ("disturbance", "step force 5 % of the weight on the frame"))):
            tt, yy = t.responses[key]
            ax.plot(tt, yy * 1e3)
            ax.set_xlabel("time (s)")
            ax.set_ylabel("mean gap change (mm)")
            ax.set_title(title)
            ax.grid(True, lw=0.3)
        fig.tight_layout()
        fig.savefig(folder / "responses.png", dpi=120)
        plt.close(fig)
        names.append("responses.png")
    if t.nonlinear:
        tr = t.nonlinear["trace"]
        fig, ax = plt.subplots(figsize=(8, 4))
        ax.plot(tr["time"], tr["gap"] * 1e3, lw=0.6)
        for b in t.nonlinear["bounds_m"]:
            ax.axhline(b * 1e3, color="r", ls="--", lw=0.8)
        ax.set_xlabel("time (s)")
        ax.set_ylabel("gap h_k (mm)")
        ax.set_title(f"Nonlinear run with the tuned gains, {t.nonlinear['speed_kmh']:g} km/h, "
                     f"aero {'on' if t.nonlinear['aero'] else 'off'} (all magnets)")
        fig.tight_layout()
        fig.savefig(folder / "nonlinear_check.png", dpi=120)
        plt.close(fig)
        names.append("nonlinear_check.png")
    return names


def _fmt(x, spec=".4g"):
    if x is None:
        return "-"
    if isinstance(x, float) and not math.isfinite(x):
        return "inf"
    return format(x, spec)


def report_markdown(t: Tuning, figures: list[str]) -> str:
    d = t.to_json()
    up = t.ultimate
    L = []
    L.append("# Ziegler-Nichols tuning sheet: EMS maglev levitation loop\n")
    verdict = ("**PASSED**" if (t.gains and d["closed_loop_max_real_eig"] < 0
                                and (t.nonlinear is None or t.nonlinear["passed"]))
               else "**NOT PASSED**")
    L.append(f"Verdict: {verdict}. Rule: `{t.rule}`.\n")
    L.append("## Plant and operating point\n")
    L.append(f"* Vehicle: {t.params.vehicle.n_magnets} magnets, car length "
             f"{t.params.vehicle.length_m:g} m, weight {t.plant.info['weight_N'] / 1e3:.1f} kN; "
             f"nominal gap h0 = {t.params.magnet.nominal_gap_m * 1e3:g} mm, i0 = "
             f"{t.params.magnet.nominal_current_A:g} A, R0 = {t.params.magnet.coil_resistance_ohm:g} Ohm.")
    L.append(f"* Operating point: {t.plant.speed_kmh:g} km/h, {t.plant.at}, aero "
             f"{'on' if t.plant.aero else 'off'}; trimmed gaps "
             f"{min(t.plant.info['trim_gap_m']) * 1e3:.3f}-{max(t.plant.info['trim_gap_m']) * 1e3:.3f} mm.")
    ol = np.linalg.eigvals(t.plant.A)
    L.append(f"* Linear plant: {t.plant.A.shape[0]} states, open-loop eigenvalues with Re > 0: "
             + ", ".join(f"{z.real:.3g}{z.imag:+.3g}j" for z in ol[ol.real > 1e-9]) + ".\n")
    L.append("## Loop\n")
    L.append(f"{d['loop']}. Swept gain: {d['swept_gain']}.\n")
    L.append("## Critical point\n")
    L.append("| gain Kp (V m/A) | omega (rad/s) | period (s) | kind | unstable eigenvalues before -> after | freq.-domain residual |")
    L.append("|---|---|---|---|---|---|")
    for cr in up.crossings:
        L.append(f"| {cr.gain:.5g} | {cr.omega:.4g} | {_fmt(cr.period_s)} | {cr.kind} | "
                 f"{cr.n_before} -> {cr.n_after} | {cr.freq_residual:.1e} |")
    L.append("")
    L.append("Stable windows: " + ", ".join(f"({w[0]:.4g}, {_fmt(w[1])})" for w in up.windows)
             + (". " if up.windows else "none. "))
    L.append(up.reason + ".\n")
    if up.applicable:
        L.append(f"**K_cr = {up.K_cr:.5g} V m/A, T_cr = {up.T_cr * 1e3:.4g} ms** "
                 f"(f = {1 / up.T_cr:.4g} Hz).\n")
        L.append("`control.margin()` on this plant would return one crossing only; the tuner "
                 "takes every crossing from the closed-loop eigenvalues (physics-notes s.4).\n")
    L.append("## Rule and gains\n")
    if t.gains:
        a, ti, td = RULES[t.rule]
        L.append(f"{t.rule}: Kp = {a:.4g} K_cr" + (f", Ti = {ti:.4g} T_cr" if ti else "")
                 + (f", Td = {td:.4g} T_cr" if td else "") + ".\n")
        L.append(f"| Kp (V m/A) | Ki (V m/(A s)) | Kd (V m s/A) |\n|---|---|---|\n| "
                 f"{t.gains['kp']:.5g} | {t.gains['ki']:.5g} | {t.gains['kd']:.5g} |\n")
        inside = up.window[0] < t.gains["kp"] < up.window[1]
        L.append(f"Kp lies {'inside' if inside else 'OUTSIDE'} the design window.\n")
    else:
        L.append("No gains: Ziegler-Nichols does not apply here (see above).\n")
    if t.margins:
        m = t.margins
        L.append("## Margins of the tuned loop\n")
        L.append("| closed-loop max Re (1/s) | gain margin lower | gain margin upper | phase margin (deg) | delay margin (ms) | Ms |")
        L.append("|---|---|---|---|---|---|")
        L.append(f"| {m.max_real_eig:.4g} | {m.gm_lower:.4g} | {m.gm_upper:.4g} | "
                 f"{m.pm_deg:.3g} | {m.delay_margin_s * 1e3:.3g} | {m.ms:.3g} |\n")
        L.append("Gain margins are factors on the whole controller (the loop is stable between "
                 "them); phase and delay margins are common to every channel.\n")
    if t.other_points:
        L.append("### The same gains at other operating points\n")
        L.append("| speed (km/h) | where | aero | closed-loop max Re (1/s) | gm lower | gm upper | PM (deg) | delay margin (ms) | Ms |")
        L.append("|---|---|---|---|---|---|---|---|---|")
        for r in t.other_points:
            if "error" in r:
                L.append(f"| {r['speed_kmh']:g} | {r['at']} | {'on' if r['aero'] else 'off'} | "
                         f"no trim: {r['error']} | | | | | |")
                continue
            L.append(f"| {r['speed_kmh']:g} | {r['at']} | {'on' if r['aero'] else 'off'} | "
                     f"{r['max_real_eig']:.4g} | {r['gm_lower']:.3g} | {r['gm_upper']:.3g} | "
                     f"{r['pm_deg']:.3g} | {r['delay_margin_s'] * 1e3:.3g} | {r['ms']:.3g} |")
        worst = min((r for r in t.other_points if "error" not in r),
                    key=lambda r: min(1 / max(r["gm_lower"], 1e-12), r["gm_upper"]), default=None)
        if worst is not None:
            L.append("")
            L.append(f"Thinnest: {worst['speed_kmh']:g} km/h, {worst['at']}: the loop is stable for "
                     f"controller factors {worst['gm_lower']:.3g}-{worst['gm_upper']:.3g} only. "
                     "Over a girder the vehicle-girder coupling (the girder's modes in the loop) "
                     "eats into the margins of a design tuned on the rigid approach.\n")
    if t.nonlinear:
        n = t.nonlinear
        L.append("## Nonlinear verification\n")
        L.append(f"Run over {t.params.guideway.n_spans} spans at {n['speed_kmh']:g} km/h, aero "
                 f"{'on' if n['aero'] else 'off'}, with irregularity: gaps "
                 f"{n['gap_min'] * 1e3:.2f}-{n['gap_max'] * 1e3:.2f} mm (bounds "
                 f"{n['bounds_m'][0] * 1e3:g}-{n['bounds_m'][1] * 1e3:g} mm), car-body "
                 f"a_v,max {n['a_v_max']:.3g} m/s^2: **{'passed' if n['passed'] else 'FAILED'}**"
                 + (f" ({n['message']})" if n["message"] else "") + ".\n")
    if t.paper:
        L.append("## The paper's Table 3 side by side\n")
        L.append("Table 3: K_cr = 0.095, T_cr = 0.15 s, Kp = 0.043, Ki = 0.34 (Kp = 0.45 K_cr, "
                 "Ki = 0.54 K_cr/T_cr).\n")
        L.append("| model | crossings (Kp: period) | stable windows | K_cr | T_cr (s) | Table 3 gains: max Re (1/s) |")
        L.append("|---|---|---|---|---|---|")
        for r in t.paper:
            cr = "; ".join(f"{x['gain']:.4g}: {_fmt(x['period_s'], '.3g')} s"
                           for x in r.get("crossings", [])) or "-"
            wins = ", ".join(f"({w[0]:.3g}, {_fmt(w[1], '.3g') if w[1] is not None else 'inf'})"
                             for w in r.get("stable_windows", [])) or "none"
            neutral = " (and a neutral pole at s = 0)" if r.get("neutral_pole_at_zero") else ""
            L.append(f"| {r['case']} | {cr} | {wins} | {_fmt(r['K_cr'])} | {_fmt(r['T_cr'])} | "
                     f"{r['table3_max_real_eig']:.3g}{neutral} |")
        L.append("")
        L.append("Table 3 is not reproducible from the paper's own equations: with its printed "
                 "signs the P loop has only a *lower* critical gain (stable above it, with a "
                 "period of seconds), and Table 3's gains leave unstable poles; with physical "
                 "signs no gain of the flux-only law levitates the vehicle. T_cr = 0.15 s is "
                 "almost exactly the girder's first period (1/6.48 Hz = 0.154 s), which suggests "
                 "Yau's oscillation was a vehicle-girder mode. No interpretation found here makes "
                 "Table 3 come out.\n")
    L += markdown_tail(d["assumptions"], figures)
    return "\n".join(L)


def markdown_tail(assumptions: list[str], figures: list[str]) -> list[str]:
    """The closing sections every report shares: its assumptions, then its figures."""
    L = ["## Assumptions\n"] + [f"* {a}" for a in assumptions] + [""]
    if figures:
        L.append("## Figures\n")
        L += [f"![{f}]({f})\n" for f in figures]
    return L


def write(t: Tuning, out: Path) -> None:
    """zn.json, zn_report.md and figures into ``out`` (atomically: a temp folder, then moved)."""
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}."))
    try:
        figs = _figures(t, tmp)
        data = t.to_json()
        if data["nonlinear_check"]:
            data["nonlinear_check"] = {k: v for k, v in data["nonlinear_check"].items() if k != "trace"}
        (tmp / "zn.json").write_text(json.dumps(json_clean(data), indent=2) + "\n")
        (tmp / "zn_report.md").write_text(report_markdown(t, figs))
        out.mkdir(parents=True, exist_ok=True)
        for f in tmp.iterdir():
            f.replace(out / f.name)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def json_clean(x):
    """JSON-safe copy: numpy scalars and arrays to Python, non-finite floats to None."""
    if isinstance(x, dict):
        return {k: json_clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [json_clean(v) for v in x]
    if isinstance(x, np.ndarray):
        return json_clean(x.tolist())
    if isinstance(x, (np.floating, np.integer, np.bool_)):
        x = x.item()
    if isinstance(x, float) and not math.isfinite(x):
        return None
    return x
