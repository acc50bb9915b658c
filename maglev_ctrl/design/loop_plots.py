"""Bode and Nyquist drawings of a multi-loop return ratio ``L = -C P`` from its
characteristic loci, with the margins marked (the tuning sheet and the robust design's
report draw with these; nothing here computes a margin, every value is passed in).

* :class:`LoopView`: the loci ``l_i(jw)`` on a frequency grid (rad/s), the margins and the
  number of open-loop poles of ``L`` in the right half-plane and at ``s = 0``;
* :func:`track_loci`: the loci in a continuous order along frequency (the eigensolver's
  order is arbitrary), so that each one's phase can be unwrapped;
* :func:`encirclements`: the counter-clockwise encirclements of -1 over the whole Nyquist
  contour (generalised Nyquist criterion, from ``det(I + L) = prod(1 + l_i)``);
* :func:`bode_axes`, :func:`nyquist_axes` draw into given axes; :func:`bode_figure`,
  :func:`nyquist_figure` make the figures both reports write.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..render import pyplot

__all__ = ["LoopView", "track_loci", "encirclements", "axis_crossings", "crossover_phases",
           "bode_axes", "nyquist_axes", "bode_figure", "nyquist_figure"]


@dataclass
class LoopView:
    """What a Bode / Nyquist figure of ``L = -C P`` shows.

    ``omega``: the grid, rad/s (increasing); ``loci``: the eigenvalues of ``L(jw)``, shape
    (len(omega), K); the loop is stable for factors on the controller in (``gm_lower``,
    ``gm_upper``); ``pm_deg`` (deg) and ``delay_margin_s`` (s): common to every channel;
    ``crossover_rad_s``: where a locus has ``|l| = 1`` (rad/s); ``n_unstable``: poles of
    ``L`` with Re s > 0 (those of the open-loop plant); ``n_integrators``: poles of ``L`` at
    ``s = 0`` (the controller's integrators), passed on the right by the contour."""

    omega: np.ndarray
    loci: np.ndarray
    gm_lower: float
    gm_upper: float
    pm_deg: float
    delay_margin_s: float
    crossover_rad_s: list
    n_unstable: int
    n_integrators: int


def _wrap(x: float) -> float:
    """``x`` (rad) into [-pi, pi)."""
    return (x + math.pi) % (2 * math.pi) - math.pi


def track_loci(loci: np.ndarray) -> np.ndarray:
    """The loci reordered so that column j is one continuous locus: at each frequency the
    least relative-distance assignment to the previous frequency's values."""
    from scipy.optimize import linear_sum_assignment

    out = np.array(loci, dtype=complex)
    for i in range(1, len(out)):
        prev, cur = out[i - 1], out[i]
        scale = np.abs(prev[:, None]) + np.abs(cur[None, :]) + 1e-300
        cost = np.abs(cur[None, :] - prev[:, None]) / scale
        out[i] = cur[linear_sum_assignment(cost)[1]]
    return out


def distinct_loci(tracked: np.ndarray, rtol: float = 1e-6) -> list[tuple[int, int]]:
    """``(column, how many coincide with it)`` of the tracked loci that differ (relative
    ``rtol`` at every frequency): the magnets' symmetric modes give coinciding loci."""
    groups: list[list[int]] = []
    for j in range(tracked.shape[1]):
        for g in groups:
            ref = tracked[:, g[0]]
            if np.all(np.abs(tracked[:, j] - ref) <= rtol * (1 + np.abs(ref))):
                g.append(j)
                break
        else:
            groups.append([j])
    return [(g[0], len(g)) for g in groups]


def encirclements(loci: np.ndarray, n_integrators: int) -> int:
    """Counter-clockwise encirclements of -1 by the characteristic loci over the Nyquist
    contour (``omega`` from -inf to inf, passing the ``n_integrators`` poles at ``s = 0`` on
    the right, closed at infinity): the winding of ``det(I + L) = prod(1 + l_i)`` around 0.
    The ``omega > 0`` half is unwrapped on the grid; the ``omega < 0`` half is its mirror
    image (the same change of angle); on the small half-circle around ``s = 0`` the angle
    changes by about ``-n_integrators pi`` (``L ~ 1/s`` per integrator), exactly by the
    value congruent to ``2 arg det`` at the lowest frequency nearest that; at infinity by
    the value congruent to ``-2 arg det`` at the highest one nearest 0. Closed-loop stable
    if and only if it equals the open-loop poles of ``L`` with Re s > 0. The grid's lowest
    frequency must lie where the integrators dominate (the angle of ``det`` within 90 deg of
    its limit), below the plant's slowest dynamics."""
    ph = np.unwrap(np.angle(np.prod(1 + np.asarray(loci), axis=1)))
    small = -n_integrators * math.pi + _wrap(2 * ph[0] + n_integrators * math.pi)
    big = _wrap(-2 * ph[-1])
    return int(round((2 * (ph[-1] - ph[0]) + small + big) / (2 * math.pi)))


def axis_crossings(omega: np.ndarray, tracked: np.ndarray) -> list[tuple[float, float, int]]:
    """Where a tracked locus crosses the negative real axis (its unwrapped phase passes an
    odd multiple of 180 deg): ``(omega rad/s, |l| there, column)``, interpolated linearly in
    log omega and log |l|. A factor ``1 / |l|`` on the controller puts that point on -1."""
    out = []
    lw = np.log(omega)
    for j in range(tracked.shape[1]):
        ph = np.unwrap(np.angle(tracked[:, j]))
        k = np.floor((ph + math.pi) / (2 * math.pi))        # which odd multiple is below
        lm = np.log(np.abs(tracked[:, j]))
        for i in np.nonzero(np.diff(k))[0]:
            level = (max(k[i], k[i + 1])) * 2 * math.pi - math.pi
            t = (level - ph[i]) / (ph[i + 1] - ph[i])
            out.append((float(np.exp(lw[i] + t * (lw[i + 1] - lw[i]))),
                        float(np.exp(lm[i] + t * (lm[i + 1] - lm[i]))), j))
    return out


def crossover_phases(omega: np.ndarray, tracked: np.ndarray) -> list[tuple[float, float]]:
    """At each crossing of ``|l| = 1`` by a tracked locus: ``(omega rad/s, unwrapped phase
    deg)``, interpolated linearly in log omega."""
    out = []
    lw = np.log(omega)
    for j in range(tracked.shape[1]):
        ph = np.degrees(np.unwrap(np.angle(tracked[:, j])))
        s = np.log(np.abs(tracked[:, j]))
        for i in np.nonzero(np.sign(s[:-1]) * np.sign(s[1:]) < 0)[0]:
            t = s[i] / (s[i] - s[i + 1])
            out.append((float(np.exp(lw[i] + t * (lw[i + 1] - lw[i]))),
                        float(ph[i] + t * (ph[i + 1] - ph[i]))))
    return out


def _nearest_odd_180(deg: float) -> float:
    return 360.0 * math.floor((deg + 180.0) / 360.0 + 0.5) - 180.0


def _gm_points(v: LoopView, crossings) -> dict:
    """The axis crossings that are the lower and upper gain margins (factor 1/|l| nearest
    each, relative), as ``{"lower": (omega, |l|), "upper": ...}``."""
    out = {}
    for key, gm in (("lower", v.gm_lower), ("upper", v.gm_upper)):
        if not (math.isfinite(gm) and gm > 0) or not crossings:
            continue
        w, mag, _ = min(crossings, key=lambda c: abs(math.log(gm * c[1])))
        if abs(math.log(gm * mag)) < 0.05:              # within 5 %: that crossing
            out[key] = (w, mag)
    return out


def _styles(tr: np.ndarray, most: int = 4) -> list[tuple]:
    """``(column, colour, line style, legend label or None)`` of the loci to draw: one per
    set of coinciding loci, labelled each; more than ``most`` sets: every locus, one label."""
    groups = distinct_loci(tr)
    if len(groups) > most:
        return [(j, f"C{j % 10}", "-", f"characteristic loci l_1 ... l_{tr.shape[1]}"
                 if j == 0 else None) for j in range(tr.shape[1])]
    return [(j, f"C{n}", "-" if n % 2 == 0 else (0, (4, 1.5)),
             f"locus l_{n + 1}" + (f" (x{mult} coinciding)" if mult > 1 else ""))
            for n, (j, mult) in enumerate(groups)]


def _hz(w: float) -> str:
    return f"{w:.4g} rad/s ({w / (2 * math.pi):.3g} Hz)"


def bode_axes(a_mag, a_ph, v: LoopView) -> None:
    """Magnitude and unwrapped phase of each distinct characteristic locus against frequency
    (Hz), with ``|l| = 1``, the gain crossover(s), the phase margin, the points on the
    negative real axis and the two gain margins marked; a legend on each axes."""
    f = v.omega / (2 * math.pi)
    tr = track_loci(v.loci)
    for j, color, ls, lab in _styles(tr):
        a_mag.loglog(f, np.abs(tr[:, j]), lw=1.1, ls=ls, color=color, label=lab)
        a_ph.semilogx(f, np.degrees(np.unwrap(np.angle(tr[:, j]))), lw=1.1, ls=ls,
                      color=color, label=lab)
    a_mag.axhline(1, color="k", lw=0.8, label="|l| = 1")
    for n, w in enumerate(v.crossover_rad_s):
        for ax in (a_mag, a_ph):
            ax.axvline(w / (2 * math.pi), color="g", ls="--", lw=0.8,
                       label=f"gain crossover {_hz(w)}" if n == 0 and ax is a_mag else None)
    cr = axis_crossings(v.omega, tr)
    a_mag.plot([c[0] / (2 * math.pi) for c in cr], [c[1] for c in cr], "v", color="0.3", ms=5,
               label="phase = -180 deg + k 360 deg (on the negative real axis)")
    for n, (key, (w, mag)) in enumerate(_gm_points(v, cr).items()):
        gm = v.gm_lower if key == "lower" else v.gm_upper
        a_mag.plot([w / (2 * math.pi)], [mag], "o", mfc="none", mec="r", ms=10, mew=1.5)
        a_mag.axhline(mag, color="r", ls=":", lw=0.8)
        verb = "lowered" if key == "lower" else "raised"
        a_mag.annotate(f"GM {key} = {gm:.3g}: C {verb} x{gm:.3g} puts\n"
                       f"|l| = {mag:.3g} at {w / (2 * math.pi):.3g} Hz on -1",
                       (w / (2 * math.pi), mag), xytext=(12, 14 if n == 0 else -30),
                       textcoords="offset points", fontsize=7, color="r",
                       arrowprops=dict(arrowstyle="->", color="r", lw=0.6))
    _phase_margin(a_ph, v, tr)
    a_mag.set_ylabel("|l_i(jw)| (-)")
    a_mag.grid(True, which="major", lw=0.3)
    a_mag.legend(fontsize=7, loc="upper right")
    a_ph.set_ylabel("arg l_i (deg, unwrapped)")
    a_ph.set_xlabel("frequency f = w / 2 pi (Hz)")
    a_ph.grid(True, which="major", lw=0.3)
    a_ph.legend(fontsize=7, loc="best")


def _phase_margin(a_ph, v: LoopView, tr: np.ndarray) -> None:
    """-180 deg + k 360 deg in the phase's range, and at the crossover with the smallest
    margin an arrow from the phase to the nearest of them, labelled PM and DM."""
    ph = np.degrees(np.unwrap(np.angle(tr), axis=0))
    lo, hi = float(ph.min()), float(ph.max())
    levels = [lev for lev in np.arange(360 * math.floor((lo + 180) / 360) - 180, hi + 360, 360)
              if lo - 60 <= lev <= hi + 60]
    for n, lev in enumerate(levels):
        a_ph.axhline(lev, color="r", lw=0.6, ls="-",
                     label="-180 deg + k 360 deg (critical phase)" if n == 0 else None)
    pts = crossover_phases(v.omega, tr)
    if not pts or not math.isfinite(v.pm_deg):
        return
    w, p = min(pts, key=lambda q: abs(q[1] - _nearest_odd_180(q[1])))
    lev = _nearest_odd_180(p)
    x = w / (2 * math.pi)
    a_ph.annotate("", xy=(x, lev), xytext=(x, p),
                  arrowprops=dict(arrowstyle="<->", color="m", lw=1.2))
    a_ph.annotate(f"PM = {v.pm_deg:.3g} deg at {x:.3g} Hz\nDM = {v.delay_margin_s * 1e3:.3g} ms",
                  (x, (p + lev) / 2), xytext=(8, 0), textcoords="offset points", fontsize=7,
                  color="m", va="center", bbox=dict(fc="w", ec="m", lw=0.5, alpha=0.9))


def nyquist_axes(a_wide, a_zoom, v: LoopView) -> int:
    """The characteristic loci over the whole contour: ``a_wide`` with the magnitude
    compressed (``log10(1 + |l|)`` at the angle of ``l``: the integrators' large loop at
    low frequency and -1 both visible; the contour's small half-circle around ``s = 0``
    dotted), ``a_zoom`` linear around -1 with the unit circle, the gain-margin points
    ``-1 / GM`` and arrows of increasing frequency. Returns the encirclement count
    (:func:`encirclements`)."""
    tr = track_loci(v.loci)
    x_lo = -min(max(1.3 / v.gm_lower if v.gm_lower > 0 else 3, 2.5), 12.0)
    zoom_box = (x_lo, 0.35 * -x_lo, 0.6 * x_lo, -0.6 * x_lo)
    per_locus = v.n_integrators / tr.shape[1]
    for n, (j, color, ls, lab) in enumerate(_styles(tr)):
        lab = None if lab is None else lab + ", w > 0"
        for ax, z, box in ((a_wide, _squash(tr[:, j]), None), (a_zoom, tr[:, j], zoom_box)):
            ax.plot(z.real, z.imag, lw=1.1, ls=ls, color=color, label=lab)
            ax.plot(z.real, -z.imag, lw=0.7, ls=":", color=color,
                    label="mirror image, w < 0" if n == 0 else None)
            _arrows(ax, z, color, box)
        if per_locus == int(per_locus) and per_locus > 0:
            z0 = _squash(tr[0, j])
            th0 = math.atan2(z0.imag, z0.real)
            dth = -per_locus * math.pi + _wrap(2 * th0 + per_locus * math.pi)
            arc = abs(z0) * np.exp(1j * (-th0 + np.linspace(0, 1, 100) * dth))
            a_wide.plot(arc.real, arc.imag, color=color, lw=0.8, ls=(0, (1, 2)),
                        label="s -> 0 past the integrators (|l| -> inf)" if n == 0 else None)
    th = np.linspace(0, 2 * np.pi, 400)
    for r in (1, 10, 1e2, 1e4, 1e6):
        rr = math.log10(1 + r)
        a_wide.plot(rr * np.cos(th), rr * np.sin(th), color="0.8", lw=0.5, zorder=0)
        a_wide.annotate(f"|l| = {r:g}", (rr * math.cos(1.2), rr * math.sin(1.2)), fontsize=6,
                        color="0.5")
    a_zoom.plot(np.cos(th), np.sin(th), "k:", lw=0.6, label="|l| = 1")
    for ax, x in ((a_wide, -math.log10(2)), (a_zoom, -1.0)):
        ax.plot([x], [0], "r+", ms=14, mew=2, label="critical point -1", zorder=5)
        ax.axhline(0, color="k", lw=0.4)
        ax.axvline(0, color="k", lw=0.4)
        ax.set_aspect("equal")
    for key, gm, mk in (("lower", v.gm_lower, "s"), ("upper", v.gm_upper, "D")):
        if math.isfinite(gm) and gm > 0:
            a_zoom.plot([-1 / gm], [0], mk, mfc="none", mec="r", ms=8, mew=1.5, zorder=6,
                        label=f"-1/GM {key} = {-1 / gm:.3g} (GM {key} = {gm:.3g})")
    a_zoom.set_xlim(*zoom_box[:2])
    a_zoom.set_ylim(*zoom_box[2:])
    a_wide.set_xlabel("Re: log10(1 + |l|) cos(arg l)")
    a_wide.set_ylabel("Im: log10(1 + |l|) sin(arg l)")
    a_zoom.set_xlabel("Re l")
    a_zoom.set_ylabel("Im l")
    a_wide.set_title("whole contour, |l| compressed to log10(1 + |l|)", fontsize=9)
    a_zoom.set_title("around the critical point -1 (linear)", fontsize=9)
    a_wide.legend(fontsize=7, loc="upper right")
    a_zoom.legend(fontsize=7, loc="lower left")
    return encirclements(v.loci, v.n_integrators)


def _squash(z):
    """``z`` with its magnitude compressed to ``log10(1 + |z|)`` (its angle kept)."""
    z = np.asarray(z)
    return z / np.maximum(np.abs(z), 1e-300) * np.log10(1 + np.abs(z))


def _arrows(ax, z: np.ndarray, color: str, box=None, n: int = 4) -> None:
    """Arrows of increasing frequency on ``z`` (solid: w > 0) and on its mirror image
    (w < 0, frequency increasing the other way) at ``n`` points spaced along its arc
    length, inside ``box`` = (x0, x1, y0, y1) if given."""
    inside = np.isfinite(z)
    if box is not None:
        inside &= (z.real > box[0]) & (z.real < box[1]) & (np.abs(z.imag) < box[3])
    idx = np.nonzero(inside[:-1])[0]
    if len(idx) < 3:
        return
    s = np.cumsum(np.abs(z[idx + 1] - z[idx]))
    for q in np.linspace(0.12, 0.88, n):
        i = idx[min(int(np.searchsorted(s, q * s[-1])), len(idx) - 1)]
        for sgn, style in ((1, "-|>"), (-1, "<|-")):
            a, b = z[i], z[i + 1]
            ax.annotate("", xy=(b.real, sgn * b.imag), xytext=(a.real, sgn * a.imag),
                        arrowprops=dict(arrowstyle=style, color=color, lw=0,
                                        mutation_scale=12 if sgn > 0 else 9))


def margin_text(v: LoopView) -> str:
    """The margins in one line (for a title)."""
    fc = sorted({float(f"{w / (2 * math.pi):.3g}") for w in v.crossover_rad_s})
    wc = ("-" if not fc else ", ".join(f"{x:g}" for x in fc) if len(fc) <= 3
          else f"{fc[0]:g}-{fc[-1]:g} ({len(v.crossover_rad_s)} crossings)")
    return (f"GM lower {v.gm_lower:.3g}, GM upper {v.gm_upper:.3g} (stable for C x "
            f"{v.gm_lower:.3g} ... x{v.gm_upper:.3g}), PM {v.pm_deg:.3g} deg, DM "
            f"{v.delay_margin_s * 1e3:.3g} ms, gain crossover {wc} Hz")


def bode_figure(v: LoopView, title: str):
    """A two-row Bode figure of ``v`` (:func:`bode_axes`) titled ``title``."""
    fig, (a1, a2) = pyplot().subplots(2, 1, sharex=True, figsize=(9, 8))
    bode_axes(a1, a2, v)
    a1.set_title(f"{title}\n{margin_text(v)}", fontsize=9)
    fig.tight_layout()
    return fig


def nyquist_figure(v: LoopView, title: str):
    """The two-panel Nyquist figure of ``v`` (:func:`nyquist_axes`); the title states the
    open-loop poles, the encirclements stability needs and those counted on the loci."""
    fig, (a1, a2) = pyplot().subplots(1, 2, figsize=(13, 6.5))
    n = nyquist_axes(a1, a2, v)
    verdict = "closed loop stable" if n == v.n_unstable else "closed loop UNSTABLE"
    fig.suptitle(
        f"{title}\nP = {v.n_unstable} unstable open-loop poles of L (and {v.n_integrators} "
        f"integrators at s = 0, passed on the right): {v.n_unstable} counter-clockwise "
        f"encirclements of -1 required;\ncounted on these loci (det(I + L) = prod(1 + l_i), "
        f"whole contour): N = {n} -> {verdict}. Arrows: increasing w.", fontsize=9)
    fig.tight_layout()
    return fig
