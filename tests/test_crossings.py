"""Stability-boundary crossings of the P-gain sweep, however close: every crossing of the
default loop confirmed by closed-loop eigenvalues either side and, independently, by the
characteristic loci of the plant; textbook loops with two crossings inside one step of the
sweep against their closed forms (tune/Z-N workflow itself: tests/test_tune.py)."""

import math

import control
import numpy as np
import pytest
from scipy.optimize import brentq, linear_sum_assignment

from maglev_ctrl.design.crossings import UNSTABLE_TOL, gain_sweep, ultimate_point
from maglev_ctrl.design.linearise import LinearPlant, linearize
from maglev_ctrl.design.loop import Loop, closed_loop_eigenvalues, loop_frequency_response
from maglev_ctrl.physics.model import Model
from maglev_ctrl.physics.parameters import paper

#: the crossings of the default loop (tune: paper preset, standstill, rigid approach), V m/A.
#: The pairs 0.05929 / 0.05933, 1.6049 / 1.6091, 125.00 / 125.07 and 1262.51 / 1262.57 lie
#: inside one step of the 200-per-decade sweep (1.2 %); 129.29 and 1266.54 are six pairs of
#: the magnets' symmetric flux modes at once (no mechanical participation), 0.0552 two real
#: rigid-body ones.
DEFAULT_GAINS = [0.055187638, 0.059287340, 0.059326733, 1.6049055, 1.6091032, 125.00176,
                 125.06993, 129.29159, 1262.5107, 1262.5708, 1266.5426]


@pytest.fixture(scope="module")
def plant():
    return linearize(Model(paper()), 0.0, "approach")


@pytest.fixture(scope="module")
def up(plant):
    return ultimate_point(plant)


def _n_rhp(plant, k: float) -> int:
    return int(np.sum(closed_loop_eigenvalues(plant, Loop(), k).real > UNSTABLE_TOL))


def test_default_loop_every_crossing_confirmed_by_eigenvalues(plant, up):
    """All 11 crossings (the physics-notes audit named 8: it missed 0.05933 and 1262.57), each
    one confirmed by the closed-loop eigenvalues at gain (1 -+ 1e-6): the number of unstable
    ones changes there by the crossing's count, in the direction of its kind; between
    crossings the count is the one the crossings imply."""
    gains = [c.gain for c in up.crossings]
    assert gains == pytest.approx(DEFAULT_GAINS, rel=2e-7)
    assert min(b / a - 1 for a, b in zip(gains, gains[1:])) > 4e-5   # > 1e-6 apart, clearly
    for c in up.crossings:
        below, above = _n_rhp(plant, c.gain * (1 - 1e-6)), _n_rhp(plant, c.gain * (1 + 1e-6))
        assert (below, above) == (c.n_before, c.n_after)
        assert np.sign(above - below) == (1 if c.kind == "destabilising" else -1)
        assert c.freq_residual < 1e-9                 # det(I - k G(jw)) = 0 there
    for a, b in zip(up.crossings, up.crossings[1:]):
        assert a.n_after == b.n_before == _n_rhp(plant, math.sqrt(a.gain * b.gain))
    assert _n_rhp(plant, 1e-4) == up.crossings[0].n_before
    assert _n_rhp(plant, 1e5) == up.crossings[-1].n_after


def test_default_loop_ultimate_point_unchanged(up):
    """K_cr, T_cr and the stable windows are the ones the count-based sweep found (its
    crossings bounding the windows were well separated): identical to round-off."""
    assert up.applicable
    assert up.K_cr == pytest.approx(125.00176212443195, rel=1e-12)
    assert up.T_cr == pytest.approx(8.267078859357069e-3, rel=1e-12)
    assert up.windows == [pytest.approx((0.055187637969, 0.059287339964), rel=1e-10),
                          pytest.approx((1.609103172209, 125.001762124432), rel=1e-10)]


def _loci_crossings(plant, w_lo=1e-2, w_hi=1e6, per_decade=400):
    """(k, w) for each characteristic locus mu(w) of P(jw) (the loop's frequency response at
    unit gain) crossing the positive real axis: det(I - k P(jw)) = 0, k = 1/mu, a
    closed-loop eigenvalue at jw. The loci are followed by least-distance assignment on a log
    grid in w; a step is bisected while two loci that could be confused are near the axis."""

    def mu(w):
        return np.linalg.eigvals(loop_frequency_response(plant, Loop(), np.atleast_1d(w), 1.0))

    ws = np.logspace(math.log10(w_lo), math.log10(w_hi),
                     int(per_decade * math.log10(w_hi / w_lo)) + 1)
    M = mu(ws)
    out = []
    stack = [(ws[i], M[i], ws[i + 1], M[i + 1]) for i in range(len(ws) - 1)]
    while stack:
        a, Ma, b, Mb = stack.pop()
        Mb = Mb[linear_sum_assignment(np.abs(Ma[:, None] - Mb[None, :]))[1]]
        d = 3 * np.abs(Mb - Ma)
        D = np.minimum(np.abs(Ma[:, None] - Ma[None, :]), np.abs(Mb[:, None] - Mb[None, :]))
        same = np.maximum(np.abs(Ma[:, None] - Ma[None, :]), np.abs(Mb[:, None] - Mb[None, :]))
        same = same <= 1e-9 * np.abs(Ma)[:, None]
        axis = (np.minimum(np.abs(Ma.imag), np.abs(Mb.imag)) < d) | (Ma.imag * Mb.imag <= 0)
        confused = (D < np.maximum(d[:, None], d[None, :])) & ~same & axis[:, None]
        np.fill_diagonal(confused, False)
        if confused.any() and b / a - 1 > 1e-12:
            m = math.sqrt(a * b)
            Mm = mu(m)[0]
            stack += [(a, Ma, m, Mm), (m, Mm, b, Mb)]
            continue
        for i in np.nonzero((Ma.imag * Mb.imag < 0) & (Ma.real > 0) & (Mb.real > 0))[0]:
            def locus(w, i=i, a=a, b=b, Ma=Ma, Mb=Mb):
                t = math.log(w / a) / math.log(b / a)
                m = mu(w)[0]
                return m[np.argmin(np.abs(m - (Ma[i] + t * (Mb[i] - Ma[i]))))]
            w = brentq(lambda w: locus(w).imag, a, b, xtol=1e-13 * b)
            out.append((1.0 / locus(w).real, w))
    return sorted(out)


def test_default_loop_crossings_are_the_characteristic_loci_crossings(plant, up):
    """Independently of the eigenvalue sweep: the gains where a characteristic locus of the
    plant crosses the positive real axis (complex crossings, one locus per eigenvalue pair),
    and 1/mu for the real positive eigenvalues mu of P(0) (real crossings), with k in the
    sweep's range, are the crossings found, each as many times as eigenvalues cross."""
    loci = [k for k, w in _loci_crossings(plant) if 1e-4 < k < 1e5]
    P0 = np.linalg.eigvals(plant.Ce @ np.linalg.solve(-plant.A, plant.B))
    real = [1.0 / m.real for m in P0 if abs(m.imag) < 1e-12 and 1e-4 < 1.0 / m.real < 1e5]
    expected = []
    for c in up.crossings:
        n = abs(c.n_after - c.n_before)
        expected += [c.gain] * (n if c.omega == 0 else n // 2)
    assert sorted(loci + real) == pytest.approx(expected, rel=1e-9)
    assert len(expected) == 2 + 8 * 1 + 2 * 6        # 2 real, 8 single pairs, 2 x 6 pairs


# ---- textbook loops with two crossings inside one step of the sweep --------------------------

def _plant(*loops) -> LinearPlant:
    """Independent SISO loops (num, den) side by side, each closed as den + k num = 0 (negative
    feedback, as tests/test_tune.py: _siso), with a common gain: a LinearPlant with K loops."""
    sys = control.ss(control.tf(*loops[0]))
    for num, den in loops[1:]:
        sys = control.append(sys, control.ss(control.tf(num, den)))
    sys = control.ss(sys.A, sys.B, -np.asarray(sys.C), -np.asarray(sys.D))
    n, K = sys.nstates, len(loops)
    return LinearPlant(sys, [f"x{i}" for i in range(n)], [f"u{i}" for i in range(K)],
                       [f"e{i}" for i in range(K)], np.zeros(n), {}, 0.0, "approach", False, K)


def _exact(num, den, k_min=1e-4, k_max=1e5) -> list[tuple]:
    """Every crossing of den(s) + k num(s) = 0 in closed form: s = j w with k = -den/num real
    positive, i.e. the real roots w >= 0 of Im(den(jw) conj(num(jw))); direction: the sign of
    Re ds/dk = Re(-num / (den' + k num')). Returns (k, w, +1 destabilising / -1, count)."""
    def in_w(c):
        c = np.atleast_1d(np.asarray(c, float))
        return np.array([c[i] * 1j ** (len(c) - 1 - i) for i in range(len(c))])
    im = np.trim_zeros(np.polymul(in_w(den), np.conj(in_w(num))).imag, "f")
    roots = np.roots(im) if len(im) > 1 else []
    out = []
    for w in {0.0} | {float(r.real) for r in roots if abs(r.imag) < 1e-9 * abs(r) and r.real > 0}:
        s, q = 1j * w, np.polyval(num, 1j * w)
        k = -np.polyval(den, s) / q
        if abs(k.imag) <= 1e-9 * abs(k) and k_min < k.real < k_max:
            ds = -q / (np.polyval(np.polyder(den), s) + k.real * np.polyval(np.polyder(num), s))
            out.append((k.real, w, int(np.sign(ds.real)), 1 if w == 0 else 2))
    return sorted(out)


def _found(crossings) -> list[tuple]:
    return [(c.gain, c.omega, 1 if c.kind == "destabilising" else -1, abs(c.n_after - c.n_before))
            for c in crossings]


def _check(loops, crossings):
    """The sweep's crossings are the closed-form ones of the loops (gain to 1e-9, omega to
    1e-9, direction and count exactly), and its counts follow them."""
    exact = sorted(sum((_exact(*lp) for lp in loops), []))
    found = _found(crossings)
    assert [f[2:] for f in found] == [e[2:] for e in exact]
    assert [f[0] for f in found] == pytest.approx([e[0] for e in exact], rel=1e-9)
    assert [f[1] for f in found] == pytest.approx([e[1] for e in exact], rel=1e-9, abs=1e-9)
    for a, b in zip(crossings, crossings[1:]):
        assert a.n_after == b.n_before


def _one_step(sweep, k_lo, k_hi) -> tuple[int, int]:
    """The sweep's grid counts on either side of [k_lo, k_hi], asserting the interval lies
    inside one step of the grid: what a detector counting unstable eigenvalues sees."""
    ks = sweep["gains"]
    i = int(np.searchsorted(ks, k_lo)) - 1
    assert ks[i] < k_lo < k_hi < ks[i + 1]
    return int(sweep["counts"][i]), int(sweep["counts"][i + 1])


def test_two_destabilising_pairs_inside_one_step_are_two_crossings():
    """(s+1)^3 + k and (s/2+1)^3 + k / c: Routh K_u = 8 (w = sqrt 3) and 8 c (w = 2 sqrt 3),
    c = 1.0005: the grid count jumps 0 -> 4 in one step, so counting reports one crossing;
    both are found, each with its frequency."""
    c = 1.0005
    loops = [([1.0], [1, 3, 3, 1]), ([1 / c], [1 / 8, 3 / 4, 3 / 2, 1])]
    crossings, windows, sweep = gain_sweep(_plant(*loops), Loop())
    assert _one_step(sweep, 8.0, 8.0 * c) == (0, 4)
    _check(loops, crossings)
    assert [(x.gain, x.omega) for x in crossings] == [
        pytest.approx((8.0, math.sqrt(3)), rel=1e-9),
        pytest.approx((8 * c, 2 * math.sqrt(3)), rel=1e-9)]
    assert windows == [pytest.approx((0.0, 8.0), rel=1e-9)]


def test_a_pair_entering_as_another_leaves_inside_one_step_is_found():
    """(s+1)^3 + k destabilises at 8 while s^2 - s + 1 + (k/c)(s + 1) = s^2 + (k/c - 1) s +
    (1 + k/c) stabilises at k = c = 8.004 (w = sqrt 2): the grid count is 2 on both sides of
    the step, so counting sees nothing; both crossings are found."""
    c = 8.004
    loops = [([1.0], [1, 3, 3, 1]), ([1 / c, 1 / c], [1, -1, 1])]
    crossings, windows, sweep = gain_sweep(_plant(*loops), Loop())
    assert _one_step(sweep, 8.0, c) == (2, 2)
    _check(loops, crossings)
    assert [(x.gain, x.omega, x.kind) for x in crossings] == [
        (pytest.approx(8.0, rel=1e-9), pytest.approx(math.sqrt(3), rel=1e-9), "destabilising"),
        (pytest.approx(c, rel=1e-9), pytest.approx(math.sqrt(2), rel=1e-9), "stabilising")]
    assert windows == []


def _touching(k1: float, k2: float, W: float) -> tuple:
    """A loop whose root locus enters the right half-plane at k1 and leaves it at k2: the
    cubic s^3 + a2 s^2 + a1 s + a0 with a2 = 1 + k, a1 = 1 + k1 k2 + k, a0 = 1 + (2 + k1 k2 +
    k1 + k2) k has the Hurwitz determinant a2 a1 - a0 = (k - k1)(k - k2); frequencies scaled
    by W. The crossing pair is at w = W sqrt(a1)."""
    a1 = 1 + k1 * k2
    b0 = 1 + a1 + k1 + k2
    return [W, W ** 2, b0 * W ** 3], [1, W, a1 * W ** 2, W ** 3]


def test_a_root_locus_touching_the_axis_twice_within_0_1_percent():
    """The pair enters the right half-plane at k1 = 2 and leaves at k2 = 1.0008 k1 inside one
    step of the sweep, the grid count is 0 around it (counting sees nothing): both crossings
    are found at the Routh gains, with w = W sqrt(1 + k1 k2 + k); the followed eigenvalue's
    real part changes sign between them, and the eigenvalues at their geometric mean say so."""
    k1, k2, W = 2.0, 2.0 * 1.0008, 1000.0
    loops = [_touching(k1, k2, W)]
    plant = _plant(*loops)
    crossings, windows, sweep = gain_sweep(plant, Loop())
    assert _one_step(sweep, k1, k2) == (0, 0)
    _check(loops, crossings)
    assert [x.gain for x in crossings] == pytest.approx([k1, k2], rel=1e-9)
    assert [x.omega for x in crossings] == pytest.approx(
        [W * math.sqrt(1 + k1 * k2 + k) for k in (k1, k2)], rel=1e-9)
    assert [x.kind for x in crossings] == ["destabilising", "stabilising"]
    assert windows == [pytest.approx((0.0, k1), rel=1e-9), pytest.approx((k2, math.inf), rel=1e-9)]
    k, B = sweep["tracked_gains"], sweep["branches"]
    inside = (k > k1) & (k < k2)
    assert inside.any() and (B[inside].real.max(axis=0) > UNSTABLE_TOL).sum() == 2
    assert closed_loop_eigenvalues(plant, Loop(), math.sqrt(k1 * k2)).real.max() > 1e-5


@pytest.mark.parametrize("seed", [0, 1, 4, 6, 8, 9, 10])
def test_random_textbook_loops_match_the_closed_form(seed):
    """Random stable/unstable SISO loops of order 2-6 (fixed seeds; 0: none in the range, the
    others 1-3): every crossing in the sweep's range, its frequency, direction and count,
    from the closed form."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 7))
    poles = rng.normal(-0.5, 2, n).astype(complex)
    for i in range(0, n - 1, 2):                  # complex pairs, and one real pole if n is odd
        poles[i] += 1j * abs(rng.normal(0, 5))
        poles[i + 1] = np.conj(poles[i])
    zeros = rng.normal(-1, 2, int(rng.integers(0, n)))
    loop = (np.atleast_1d(np.poly(zeros)) * 10 ** rng.uniform(-2, 2), np.real(np.poly(poles)))
    crossings, _, _ = gain_sweep(_plant(loop), Loop())
    _check([loop], crossings)


def test_eigenvalues_passing_through_each_other_on_the_axis():
    """Two decoupled pairs on one line, in opposite directions: lambda_A = (k - 3) + 5j
    crosses at k = 3 going right, lambda_B = -(k - kB) + 5j at kB = 3.0003 going left; they
    pass through each other on the axis inside one step of the sweep. Assigned to the nearest
    eigenvalue they seem to bounce off each other (no crossing), and the grid count is 2 on
    both sides; followed by prediction, both crossings are found."""
    kB = 3.0003

    def eig(k):
        a, b = (k - 3.0) + 5j, -(k - kB) + 5j
        return np.array([a, np.conj(a), b, np.conj(b), -1.0, -2.0 + 3j, -2.0 - 3j])

    crossings, windows, sweep = gain_sweep(None, None, eig_fun=eig)
    assert _one_step(sweep, 3.0, kB) == (2, 2)
    assert [(c.gain, c.omega, c.kind, c.n_before, c.n_after) for c in crossings] == [
        (pytest.approx(3.0, rel=1e-12), pytest.approx(5.0), "destabilising", 2, 4),
        (pytest.approx(kB, rel=1e-12), pytest.approx(5.0), "stabilising", 4, 2)]
    assert windows == []


@pytest.mark.parametrize("c, expected", [(1.0, [(8.0, 0, 4)]),
                                         (1.0 + 1e-6, [(8.0, 0, 2), (8.000008, 2, 4)])])
def test_one_crossing_per_gain_however_close(c, expected):
    """Two copies of 1/(s+1)^3, the second with gain 1/c: Routh K_u = 8 and 8 c, both at
    w = sqrt 3. Equal (c = 1, a double pair): one crossing of 4 eigenvalues; 1e-6 apart: two
    crossings at the same frequency."""
    loops = [([1.0], [1, 3, 3, 1]), ([1 / c], [1, 3, 3, 1])]
    crossings, _, _ = gain_sweep(_plant(*loops), Loop())
    assert [(x.gain, x.n_before, x.n_after) for x in crossings] == [
        (pytest.approx(k, rel=1e-11), a, b) for k, a, b in expected]
    assert all(x.omega == pytest.approx(math.sqrt(3), rel=1e-9) for x in crossings)


# ---- eigenvalues that interact inside one step (cases found by a randomised search) -----------

def _coupled(x1, x2, w0, dA, dB, c):
    """Two modes a = j w0 + (x - x1) dA, b = j w0 + (x - x2) dB (x = ln k) coupled by c: the
    eigenvalues of [[a, c], [c, b]] (and their conjugates) avoid each other near the axis."""
    def eig(k):
        x = math.log(k)
        a, b = 1j * w0 + (x - x1) * dA, 1j * w0 + (x - x2) * dB
        ev = np.linalg.eigvals(np.array([[a, c], [c, b]]))
        return np.concatenate([ev, np.conj(ev), [-1.0, -2.0 + 3j, -2.0 - 3j]])

    def product(x):
        """Re(l1) Re(l2), l = m +- sqrt(d^2 + c^2): changes sign wherever one of the two crosses
        the axis, whichever is which (symmetric in the two)."""
        a, b = 1j * w0 + (x - x1) * dA, 1j * w0 + (x - x2) * dB
        m, s = (a + b) / 2, np.sqrt(((a - b) / 2) ** 2 + c * c)
        return m.real ** 2 - s.real ** 2

    return eig, product


AVOIDED = {   # k0, w0 (rad/s), |d lambda / d ln k|, directions (rad), x2 - x1, |c|, arg c
    "swap": (943.1629687814275, 8.868101110142554, 0.02057099951549723, 1.064274739651395,
             4.016131768301304, 0.00021757696752978443 * 0.9168272635559038,
             2.6792426322236594e-05, 4.701384002064698),
    "tight": (466.4923753829802, 112.75903337293268, 5.008573611325644, 1.1110434503385274,
              3.374888784975526, 1.3828140170452242e-06 * 0.422973648235516,
              3.528217883658703e-06, 5.189642282699918),
    "passing": (0.47927558143521803, 2.8238290434184985, 0.02246555406367449, 0.8297079568044237,
                2.387390838772286, -1.5208085789020802e-06 * 0.1908963203569436,
                1.3462658246375002e-09, 0.5702182028158654),
    "four": (0.011494949783437514, 28.120642570365483, 0.06523035703627357, 1.32056751199875,
             4.255148271918928, 0.0023031758641395383 * 0.20773931548150548,
             5.275431121893459e-05, 5.23212055625205),
}


@pytest.mark.parametrize("name", list(AVOIDED))
def test_coupled_modes_meeting_near_the_axis(name):
    """Two coupled modes approach each other near the axis within one step of the sweep (an
    avoided crossing, or nearly passing through each other): the crossings found are the
    sign changes of Re(l1) Re(l2), from the closed form on a grid of 2e-9 in ln k refined by
    brentq, with their directions."""
    k0, w0, speed, angA, angB, dx, cabs, carg = AVOIDED[name]
    x0 = math.log(k0)
    eig, product = _coupled(x0, x0 + dx, w0, speed * np.exp(1j * angA), speed * np.exp(1j * angB),
                            cabs * np.exp(1j * carg))
    xs = np.linspace(x0 - 2e-3, x0 + 2e-3, 2_000_001)
    P = product(xs)
    exact = []
    for i in np.nonzero(np.sign(P[:-1]) != np.sign(P[1:]))[0]:
        x = brentq(product, xs[i], xs[i + 1], xtol=1e-15)
        n = [int(np.sum(eig(math.exp(x + d)).real > 0)) for d in (-1e-10, 1e-10)]
        exact.append((math.exp(x), "destabilising" if n[1] > n[0] else "stabilising"))
    crossings, _, sweep = gain_sweep(None, None, eig_fun=eig)
    assert len(exact) >= 2 and _one_step(sweep, exact[0][0], exact[-1][0])
    assert [(c.gain, c.kind) for c in crossings] == [
        (pytest.approx(k, rel=1e-9), kind) for k, kind in exact]


def test_a_real_eigenvalue_shooting_up_from_a_collision():
    """[[m, 1], [q, m]] with m = -eps - beta t, q = alpha t (t = ln(k / k0)): a complex pair
    m +- j sqrt(-q) that stabilises at t0 = -eps / beta, collides on the real axis at t = 0 and
    splits into m +- sqrt(q), the larger one entering the right half-plane and leaving it
    again where sqrt(alpha t) = eps + beta t; all inside 5e-7 in gain, one step of the sweep."""
    k0, alpha, beta, eps = (0.0375546022312595, 23.66413871718275, 5125.021769718517,
                            0.0010633043906460445)

    def eig(k):
        t = math.log(k / k0)
        m = -eps - beta * t
        return np.concatenate([np.linalg.eigvals(np.array([[m, 1.0], [alpha * t, m]])),
                               [-1.0, -2.0 + 3j, -2.0 - 3j]])

    b, d = 2 * eps * beta - alpha, math.sqrt((2 * eps * beta - alpha) ** 2 - 4 * (beta * eps) ** 2)
    ts = [-eps / beta, (-b - d) / (2 * beta ** 2), (-b + d) / (2 * beta ** 2)]
    crossings, windows, sweep = gain_sweep(None, None, eig_fun=eig)
    assert _one_step(sweep, k0 * math.exp(ts[0]), k0 * math.exp(ts[2])) == (2, 0)
    assert [(c.gain, c.kind, c.n_before, c.n_after) for c in crossings] == [
        (pytest.approx(k0 * math.exp(t), rel=1e-9), kind, a, b_) for t, kind, a, b_ in
        zip(ts, ("stabilising", "destabilising", "stabilising"), (2, 0, 1), (0, 1, 0))]
    assert crossings[0].omega == pytest.approx(math.sqrt(alpha * eps / beta), rel=1e-6)
    assert [c.omega for c in crossings[1:]] == [0.0, 0.0]


@pytest.mark.parametrize("up", [False, True])
def test_a_pair_drifting_through_the_threshold_with_round_off_is_one_crossing(up):
    """Re = UNSTABLE_TOL (1 +- ln(k / 50) / ln 100) + 3e-14 sin(1e9 k): a pair drifting
    through the threshold at k = 50 with round-off-like jitter, and reaching the axis two
    decades away (at 0.5 or 5000). One crossing where it passes the threshold (to the
    jitter), never a negative count: the axis is too far to be this crossing's, and
    refining steps whose real parts differ by round-off only would turn the jitter into
    crossings."""
    sign = 1.0 if up else -1.0

    def eig(k):
        re = UNSTABLE_TOL * (1 + sign * math.log(k / 50.0) / math.log(100.0))
        lam = re + 3e-14 * math.sin(1e9 * k) + 0.05j
        return np.array([lam, np.conj(lam), -1.0, -20.0 + 300j, -20.0 - 300j])

    crossings, windows, _ = gain_sweep(None, None, eig_fun=eig)
    kinds = [(c.kind, c.n_before, c.n_after) for c in crossings]
    assert kinds == ([("destabilising", 0, 2)] if up else [("stabilising", 2, 0)])
    assert crossings[0].gain == pytest.approx(50.0, abs=1e-3)
    assert crossings[0].omega == pytest.approx(0.05)
    assert windows == ([(0.0, crossings[0].gain)] if up else [(crossings[0].gain, math.inf)])


def test_stacked_eigenvalues_are_the_one_by_one_values(plant):
    """closed_loop_eigenvalues_many (one eigvals call per stack, the sweep's grid) gives the
    values of closed_loop_eigenvalues bit for bit, P and PI, on every magnet and on some; a
    stack longer than EIG_BATCH whose first loops have only real eigenvalues stays complex
    (a real first stack must not drop the later imaginary parts)."""
    from maglev_ctrl.design.loop import EIG_BATCH, closed_loop_eigenvalues_many

    for loop in (Loop(), Loop(channels=(0, 3), others=(2.0, 50.0, 0.0))):
        gains = [(k, ki, 0.0) for k in (1e-3, 0.06, 56.25, 130.0) for ki in (0.0, 8165.0)]
        for ki in (0.0, 8165.0):
            rows = [g for g in gains if g[1] == ki]
            many = closed_loop_eigenvalues_many(plant, loop, rows)
            for g, ev in zip(rows, many):
                assert np.array_equal(ev, closed_loop_eigenvalues(plant, loop, *g))
    s = control.ss(control.tf([1], [1, 3, 3, 1]))       # (s + 1)^3: real poles at low gain
    siso = LinearPlant(control.ss(s.A, s.B, -np.asarray(s.C), -np.asarray(s.D)),
                       ["x0", "x1", "x2"], ["u"], ["e"], np.zeros(3), {}, 0.0, "approach",
                       False, 1)
    ks = np.concatenate([np.full(EIG_BATCH, 1e-6), [5.0]])
    many = closed_loop_eigenvalues_many(siso, Loop(), [(k, 0.0, 0.0) for k in ks])
    assert many.dtype == complex
    assert np.array_equal(many[-1], closed_loop_eigenvalues(siso, Loop(), 5.0).astype(complex))
    assert abs(many[-1].imag).max() > 1.0


def test_block_eigenvalues_are_the_whole_matrix_eigenvalues(model, plant):
    """ClosedLoop takes the eigenvalues of the diagonal blocks of the closed loop's
    structure. Before the first girder each window girder mode (modal displacement and
    velocity) acts on nothing else and is a block of its own, the rest one block; at
    midspan the first window span's modes join the coupled block and the second's stay
    apart. The blocks' eigenvalues are those of the whole matrix (np.linalg.eigvals, matched
    one to one) to 1e-11 of the spectral radius, for P, PI and PID, all magnets and some
    (the others held with their own PI), at Kp = 0 too (the structure takes Kp nonzero)."""
    from maglev_ctrl.design.loop import ClosedLoop

    midspan = linearize(model, 0.0, "midspan")
    for pl, lone in ((plant, ("q_w0_", "q_w1_")), (midspan, ("q_w1_",))):
        loops = (Loop(), Loop(channels=(0, 3), others=(2.0, 50.0, 0.0)))
        for loop, gains in zip(loops, ((0.0, 0.0, 0.0), (56.25, 8165.0, 0.0))):
            cl = ClosedLoop(pl, loop)
            for g in (gains, (130.0, 0.0, 0.0), (56.25, 8165.0, 0.4), (0.0, 8165.0, 0.0)):
                whole = np.linalg.eigvals(cl.matrix(*g))
                blocks = cl.eigenvalues(*g)
                _, perm = linear_sum_assignment(np.abs(whole[:, None] - blocks[None, :]))
                assert np.abs(blocks[perm] - whole).max() < 1e-11 * np.abs(whole).max()
        names = pl.state_names
        small = [[names[i] for i in b] for grp in cl.blocks(ki=1.0) for b in grp
                 if len(b) < 10]
        assert small and all(len(b) == 2 and b[0].startswith(lone) and b[1] == "d" + b[0]
                             for b in small)
        assert len(small) == sum(n.startswith(lone) for n in names)
        big = [b for grp in cl.blocks(ki=1.0) for b in grp if len(b) >= 10]
        assert len(big) == 1 and len(big[0]) == len(names) + pl.K - 2 * len(small)


def test_the_closed_loop_matrix_is_close_loop_of_the_controller_bit_for_bit(model, plant):
    """ClosedLoop.matrix (the parts the gains leave alone kept, the swept magnets'
    feedthrough and output gains put in) is close_loop of loop.controller_matrices, every
    bit of every entry (zeros' signs too), at approach and over a girder, P, PI, PID and
    negative gains, all magnets and some with held magnets of their own PI(D), Ki swept."""
    from maglev_ctrl.design.loop import ClosedLoop, close_loop

    over = linearize(model, 300.0, 0.3)
    loops = (Loop(), Loop(channels=(0, 3), others=(2.0, 50.0, 0.0)),
             Loop(channels=(1,), others=(3.0, 20.0, 0.5)),
             Loop(channels=(2, 5), swept="ki", base=(10.0, 0.0, 0.1)))
    gains = [(0.0, 0.0, 0.0), (56.25, 0.0, 0.0), (56.25, 8165.0, 0.0), (56.25, 8165.0, 0.37),
             (1e-3, 0.0, 2.0), (0.0, 10.0, 0.0), (-5.0, 3.0, -0.2)]
    for pl in (plant, over):
        for loop in loops:
            for tf in (1e-3, 2.5e-3):
                cl = ClosedLoop(pl, loop, tf)
                for g in gains:
                    ref = close_loop(pl, loop.controller_matrices(pl.K, *g, tf=tf))
                    got = cl.matrix(*g)
                    assert got.shape == ref.shape
                    assert np.array_equal(got.view(np.uint64), ref.view(np.uint64)), (loop, g)


def test_a_plant_keeps_its_closed_loops_while_its_system_is_the_same(plant):
    """ClosedLoop.of is shared by one-gain callers of the same plant, loop and filter; a
    plant whose system is replaced gets a new one (its matrices, not the old ones)."""
    import copy
    import dataclasses

    from maglev_ctrl.design.loop import ClosedLoop

    assert ClosedLoop.of(plant, Loop()) is ClosedLoop.of(plant, Loop())
    assert ClosedLoop.of(plant, Loop()) is not ClosedLoop.of(plant, Loop(), 2e-3)
    other = copy.deepcopy(plant)
    other.sys = control.ss(2.0 * np.asarray(plant.sys.A), plant.sys.B, plant.sys.C, plant.sys.D)
    closed = ClosedLoop.of(other, Loop())
    assert closed is not ClosedLoop.of(plant, Loop())
    assert np.array_equal(closed.plant.A, 2.0 * plant.A)
    fresh = dataclasses.replace(plant)
    assert ClosedLoop.of(fresh, Loop()) is not ClosedLoop.of(plant, Loop())
    assert np.array_equal(closed_loop_eigenvalues(fresh, Loop(), 56.25, 8165.0),
                          closed_loop_eigenvalues(plant, Loop(), 56.25, 8165.0))


def test_sweep_grid_is_the_one_by_one_sweep(plant):
    """gain_sweep's stacked grid gives the crossings, windows and grid eigenvalues of the
    same sweep with the eigenvalues one gain at a time (``eig_fun``), bit for bit."""
    def one(k):
        return closed_loop_eigenvalues(plant, Loop(), k)

    c1, w1, s1 = gain_sweep(plant, Loop(), k_min=1e-2, k_max=1e3, per_decade=60)
    c2, w2, s2 = gain_sweep(plant, Loop(), k_min=1e-2, k_max=1e3, per_decade=60, eig_fun=one)
    assert [c.to_json() for c in c1] == [c.to_json() for c in c2] and w1 == w2
    assert all(np.array_equal(a, np.asarray(b, complex))
               for a, b in zip(s1["eigenvalues"], s2["eigenvalues"]))
