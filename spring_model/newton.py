"""The trust-region Newton method of every equilibrium backend, written once.

It minimises the network's energy E over the unknowns of the internal gauge (``gauge``).
Vectors are numpy arrays over this process's rows of the reduced system. A backend
(``solvers.FastSolver``: SciPy with CHOLMOD or SuperLU; ``distributed.DistributedSolver``:
PETSc over MPI) supplies what the method needs (``Backend``): the state at a point (E,
gradient, spring lengths and per-spring Hessian blocks), products with the Hessian H and
with its PSD model C (compressed springs' transverse stiffness clamped at 0), a
preconditioner, global reductions, and a positive-definiteness test of a matrix given by its
spring blocks.

The path is a function of the problem (start, network, spring constants) alone, not of the
backend, its preconditioner or the rank count, to the linear solves' tolerance:
- each step is the Newton step on H when it is admitted, else the Levenberg-Marquardt step
  on C, (C + mu s I) p = -g with s the mean |diagonal| of H; both solved by preconditioned
  CG to a relative residual set by max|g| (``cg_rtol``: 1e-2 far from the answer, tight
  near it), so the preconditioner sets how many iterations a step takes, and the step
  agrees between backends to that residual;
- mu is mu_rho (x4 after a poor step, / 4 after a good one, 0 below MU_MIN), raised x4
  while C + mu s I does not solve (C singular: a mechanism of the PSD model) or the step is
  rejected; a step that changes a spring vector by more than ``max_strain`` of its length
  is shortened to that bound (the trust region in spring strain: a cold start cannot fold
  the network);
- the Newton step is tried at the first step of a solve, after a good step at mu = 0 and
  after a taken Newton step that was not poor; it is admitted if its CG meets no negative
  curvature (a proof that H is not positive definite) and taken under the same test as an
  LM step;
- a step is taken when the energy falls by at least RHO_ACCEPT of the model's prediction
  (or, where energy differences are round-off, when E does not rise and max|g| falls);
- the solve ends at max|g| <= gtol, reached by a Newton step, at the start, or after an LM
  step where one more (polishing) Newton step is not admitted or not taken: a Newton step
  converges quadratically, so the answer lies far inside the tolerance and the answers of
  different backends agree node by node;
- after NC_AFTER PSD-model steps in a row where H was not positive definite and max|g| fell
  by less than NC_PROGRESS over them (a snap-through, which the PSD model follows slowly),
  a step along H's most negative curvature (``descend_along``) when it lowers the energy;
- the answer must be certified a minimum (``Certificate``); a stationary point that is not
  is left along a direction of negative curvature (``escape``, at most ``max_escapes``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from .errors import ConvergenceError

# CG's relative residual at a step from max|g| = G [N]: min(RTOL_MAX, max(G, RTOL_MIN)), the
# inexact Newton rule that keeps quadratic convergence (the last steps are solved tightly)
RTOL_MAX = 1e-2
RTOL_MIN = 1e-10
LINEAR_ATOL = 1e-15      # CG's absolute residual floor [N] (steps at the round-off floor)
CG_MAXITER = 400         # per attempt; a backend refreshes its preconditioner once after
RHO_ACCEPT = 1e-4
RHO_GOOD = 0.75
RHO_POOR = 0.25
MU_FIRST = 1e-6          # mu after a rejected Newton step or a collapse
MU_MIN = 1e-8            # mu_rho below this is 0
MU_MAX = 1e12
MAX_TRIALS = 80          # step trials per Newton iteration
NC_AFTER = 3             # PSD-model steps in a row on an indefinite H before a curvature step,
NC_PROGRESS = 0.5        # ... if max|g| fell by less than this factor over them
# Saddle escape: a Rayleigh quotient below ESCAPE_CURVATURE x max diag(H) is negative
# curvature (a singular mode, a mechanism, stays at round-off, ~1e-12 of it).
MAX_ESCAPES = 10
ESCAPE_CURVATURE = -1e-9
ESCAPE_LOBPCG_ITERATIONS = 80
# Certificate margins (``Certificate``): uniform k_e (b I + (a - b) n n^T), as fractions of
# each spring's stiffness; on the bent 209 sheet H - T stays positive definite up to a
# transverse fraction ~0.012, and a warm solve after +-0.01 level steps changes blocks by up
# to ~0.007 k transversally; on 10^4-module random sheets an axial 0.1 already breaks it.
MARGIN_AXIAL = 0.1
MARGIN_TRANSVERSE = 0.01
# Targeted margins, when the uniform ones are off or fail: MARGIN_GAMMA x (|D_e| + 0.1
# |D_e|_2 I), D_e the change of spring e's block since the previous certified answer (the
# drift of one warm step), else over the last Newton step, on top of a floor
# k_e (1e-5 I + (1e-3 - 1e-5) n n^T).
MARGIN_GAMMA = 2.0
MARGIN_FLOOR_AXIAL = 1e-3
MARGIN_FLOOR_TRANSVERSE = 1e-5


class Backend(Protocol):
    """The operations of one backend (vectors: this process's rows, numpy arrays)."""
    max_strain: float

    def evaluate(self, X) -> object: ...               # state: E, g, l, blocks, nx, ny, X
    def moved(self, st, p) -> object: ...              # positions X after the step p
    def dot(self, a, b) -> float: ...                  # global
    def max_abs(self, v) -> float: ...                 # global
    def all_min(self, v: float) -> float: ...
    def all_max(self, v: float) -> float: ...
    def all_true(self, v: bool) -> bool: ...
    def hess_matvec(self, st, v): ...                  # H(st) v
    def diag_scale(self, st) -> float: ...             # mean |diag H(st)|
    def max_diag(self, st) -> float: ...               # max |diag H(st)|
    def model_matvec(self, st, v): ...                 # C(st) v
    def preconditioner(self, st, kind: str, mu: float, fresh: bool): ...  # SPD M^-1
    def note_cg(self, iterations: int) -> None: ...
    def spring_change(self, p): ...                    # (2, c) capped springs' vectors
    def capped_lengths(self, st): ...                  # (c,)
    def spring_k(self): ...                            # (s,) local springs' stiffness
    def positive_definite(self, blocks, keep: bool) -> bool: ...
    def hessian_positive_definite(self, st, keep: bool) -> bool: ...
    def negative_curvature(self, st): ...              # (v, q) or None; default ``lobpcg``


# -- the strain trust region ----------------------------------------------------------------
def strain(bk, st, p, lc=None) -> float:
    """max over the capped springs of |change of the spring vector| / length, for step p."""
    a = bk.spring_change(p)
    lc = bk.capped_lengths(st) if lc is None else lc
    loc = float(np.sqrt((a[0] * a[0] + a[1] * a[1]) / (lc * lc)).max()) if len(lc) else 0.0
    return bk.all_max(loc)


def within(bk, st, p, delta: float, lmin: float) -> bool:
    """strain(p) <= delta, with a cheap sufficient test first: |change| <= 2 sqrt(2) max|p|."""
    if 2 * math.sqrt(2) * bk.max_abs(p) <= delta * lmin:
        return True
    return strain(bk, st, p) <= delta


def to_boundary(bk, st, p, d, delta: float) -> float:
    """Largest tau >= 0 with strain(p + tau d) <= delta: per spring, |a + tau b| <= delta l
    is a quadratic inequality in tau; the smallest of its roots."""
    a, b = bk.spring_change(p), bk.spring_change(d)
    lc = bk.capped_lengths(st)
    bb = b[0] * b[0] + b[1] * b[1]
    ab = a[0] * b[0] + a[1] * b[1]
    aa = a[0] * a[0] + a[1] * a[1]
    ok = bb > 0
    disc = np.maximum(ab[ok] ** 2 - bb[ok] * (aa[ok] - (delta * lc[ok]) ** 2), 0.0)
    tau = (-ab[ok] + np.sqrt(disc)) / bb[ok]
    t = bk.all_min(float(tau.min()) if len(tau) else math.inf)
    return max(t, 0.0) if math.isfinite(t) else 0.0


# -- linear solves ---------------------------------------------------------------------------
def pcg(matvec, precond, b, dot, rtol: float, maxiter: int):
    """Preconditioned CG for A x = b. Returns (x, status, iterations): status "converged"
    (|r| <= max(rtol |b|, LINEAR_ATOL)), "negative curvature" (d.A d <= 0: A is not positive
    definite) or "no convergence"."""
    x = np.zeros_like(b)
    r = b.copy()
    bn = math.sqrt(dot(b, b))
    tol = max(rtol * bn, LINEAR_ATOL)
    if bn <= tol:
        return x, "converged", 0
    z = precond(r)
    d = z.copy()
    rz = dot(r, z)
    for it in range(1, maxiter + 1):
        Ad = matvec(d)
        dAd = dot(d, Ad)
        if not dAd > 0:
            return x, "negative curvature", it
        alpha = rz / dAd
        x += alpha * d
        r -= alpha * Ad
        if math.sqrt(dot(r, r)) <= tol:
            return x, "converged", it
        z = precond(r)
        rz_new = dot(r, z)
        d *= rz_new / rz
        d += z
        rz = rz_new
    return x, "no convergence", maxiter


def cg_rtol(gnorm: float) -> float:
    """The relative residual of a step's CG at max|g| = gnorm (RTOL_MAX, RTOL_MIN)."""
    return min(RTOL_MAX, max(gnorm, RTOL_MIN))


def _solve(bk, st, kind: str, mu: float, scale: float, b, rtol: float):
    """(kind "H") H p = b, or (kind "C") (C + mu s I) p = b, to rtol; None where
    CG meets negative curvature (H is not positive definite) or does not converge (C
    singular or nearly so: a mechanism of the PSD model). The backend's preconditioner is
    refreshed once when the first attempt does not converge."""
    shift = mu * scale

    def matvec(v):
        if kind == "H":
            return bk.hess_matvec(st, v)
        out = bk.model_matvec(st, v)
        if shift:
            out += shift * v
        return out
    for fresh in (False, True):
        M = bk.preconditioner(st, kind, mu, fresh)
        if M is None:
            continue
        p, status, its = pcg(matvec, M, b, bk.dot, rtol, CG_MAXITER)
        bk.note_cg(its)
        if status == "converged":
            return p
        if status == "negative curvature":     # a proof that the matrix is indefinite
            return None
    return None


# -- the certificate ------------------------------------------------------------------------
def covers(bk, blocks, cert_blocks) -> bool:
    """Every spring block K_e(x) - M_e positive semidefinite (2 x 2: both diagonal entries
    >= 0 and the determinant >= 0): then H(x) = M + sum_e P^T B_e^T (K_e - M_e) B_e P is M
    plus a positive semidefinite matrix, positive definite because M is."""
    if cert_blocks is None:
        return bk.all_true(False)
    S = len(blocks) // 3
    C = blocks - cert_blocks
    cxx, cxy, cyy = C[:S], C[S:2 * S], C[2 * S:]
    return bk.all_true(bool(((cxx >= 0) & (cyy >= 0) & (cxx * cyy >= cxy * cxy)).all()))


def margins(k, nx, ny, *, margin: float, gamma: float, D=None, uniform: bool = True):
    """Per-spring PSD margin blocks T_e (3 S,): uniform, k_e (b I + (a - b) n n^T) (a, b the
    axial and transverse fractions MARGIN_AXIAL, MARGIN_TRANSVERSE scaled by ``margin``),
    or, when not ``uniform`` or ``margin`` is 0, targeted: a floor k_e (MARGIN_FLOOR_*) plus
    gamma (|D_e| + 0.1 |D_e|_2 I) for a reference change D (3 S,) of the blocks, so that
    changes like D (either sign) stay covered."""
    def radial(fa, fb):       # k (fb I + (fa - fb) n n^T)
        ka, kb = fa * k, fb * k
        kd = ka - kb
        return np.concatenate([kb + kd * nx * nx, kd * nx * ny, kb + kd * ny * ny])

    S = len(k)
    if uniform and margin > 0:
        return radial(margin * MARGIN_AXIAL, margin * MARGIN_TRANSVERSE)
    if gamma <= 0:
        return np.zeros(3 * S)
    f = gamma / MARGIN_GAMMA
    T = radial(f * MARGIN_FLOOR_AXIAL, f * MARGIN_FLOOR_TRANSVERSE)
    if D is not None:
        a, b, c = D[:S], D[S:2 * S], D[2 * S:]
        m = 0.5 * (a + c)
        r = np.sqrt((0.5 * (a - c)) ** 2 + b * b)
        l1, l2 = np.abs(m + r), np.abs(m - r)
        # |D| = (|l1| + |l2|)/2 I + (|l1| - |l2|)/2 (D - m I)/r
        with np.errstate(divide="ignore", invalid="ignore"):
            h = np.where(r > 0, 0.5 * (l1 - l2) / r, 0.0)
        iso = 0.5 * (l1 + l2) + 0.1 * np.maximum(l1, l2)
        T += gamma * np.concatenate([iso + h * (a - m), h * b, iso + h * (c - m)])
    return T


class Certificate:
    """Proof that an answer's reduced Hessian is positive definite, with a verified matrix
    M = H(x*) - T kept (T a sum of per-spring PSD margin blocks, ``margins``): the Hessian
    of a later answer whose every spring block exceeds M's by a PSD amount is positive
    definite too (``covers``), which certifies nearby answers (warm solves) without a new
    factorisation. Margins tried in turn: uniform (while ``margin`` > 0), targeted at the
    drift D since the previous certified answer (else over the last Newton step), none
    (M = H); a kind that fails shrinks for the workspace's life (margin / 4, gamma / 2).

    ``two_factors`` (small networks): H(x*) is tested (and kept by the backend as the exact
    preconditioner) and M only verified; otherwise one test, of M, serves both.
    ``per_spring`` False (a term that is not a sum of spring blocks, the gas): H itself.
    ``gamma`` 0: no targeted margins (their reference change D and its temporaries, 3 S
    floats each, are not made: the PETSc backend's memory at 1e6 modules).
    A backend whose test is not pivot-checked (``bk.pivot_checked`` False: a MUMPS inertia,
    whose null-pivot detection can miss the zero mode of a mechanism) never tests H itself:
    at the least M = H - floor (``margins`` without D), so a singular H is never certified.
    """

    def __init__(self, margin: float, two_factors: bool, gamma: float = MARGIN_GAMMA):
        self.margin0, self.two_factors, self.gamma0 = margin, two_factors, gamma
        self.reset()

    def reset(self) -> None:
        self.margin = self.margin0
        self.gamma = self.gamma0
        self.cert_blocks = None      # blocks of the verified M
        self.answer_blocks = None    # blocks at the last certified answer
        self.by_kept = 0             # answers certified without a new test

    def certify(self, bk, st, prev_blocks=None, per_spring: bool = True) -> bool:
        if per_spring and covers(bk, st.blocks, self.cert_blocks):
            self.by_kept += 1
            ok = True
        else:
            ref = self.answer_blocks if self.answer_blocks is not None else prev_blocks
            D = None if ref is None or self.gamma <= 0 else st.blocks - ref
            ok = self.test(bk, st, D, per_spring=per_spring)
            del D
        if ok:
            self.answer_blocks = st.blocks
        return ok

    def test(self, bk, st, D=None, uniform: bool = True, fallback: bool = True,
             per_spring: bool = True) -> bool:
        """Test H(st) through M (class docstring); False: not positive definite, or without
        ``fallback``, M was not (H itself then not tried)."""
        self.cert_blocks = None
        if not per_spring:
            return bk.hessian_positive_definite(st, keep=True)
        exact = getattr(bk, "pivot_checked", True)
        two = self.two_factors and exact
        if two:
            if not bk.hessian_positive_definite(st, keep=True):
                return False
            self.cert_blocks = st.blocks
        k = bk.spring_k()
        for kind in ("uniform", "targeted"):
            if kind == "uniform" and (self.margin <= 0 or not uniform) or \
                    kind == "targeted" and (D is None or self.gamma <= 0):
                continue
            Mb = st.blocks - margins(k, st.nx, st.ny, margin=self.margin, gamma=self.gamma,
                                     D=D, uniform=kind == "uniform")
            if bk.positive_definite(Mb, keep=not two):
                self.cert_blocks = Mb
                return True
            if kind == "uniform":
                self.margin = self.margin / 4 if self.margin > 0.01 else 0.0
            else:
                self.gamma /= 2
        if two:
            return True
        if not fallback:
            return False
        if not exact:
            Mb = st.blocks - margins(k, st.nx, st.ny, margin=0.0, gamma=MARGIN_GAMMA)
            if not bk.positive_definite(Mb, keep=True):
                return False
            self.cert_blocks = Mb
            return True
        if not bk.hessian_positive_definite(st, keep=True):
            return False
        self.cert_blocks = st.blocks
        return True


# -- negative curvature ---------------------------------------------------------------------
def lobpcg(bk, st, precond, seed):
    """A unit direction v with v.H v < ESCAPE_CURVATURE max|diag H| and its Rayleigh
    quotient, or None: LOBPCG with one vector (Rayleigh-Ritz on x, the preconditioned
    residual and the last step) from a seeded random start (``seed``: this process's
    rows' generator key)."""
    import scipy.linalg as sla
    thr = ESCAPE_CURVATURE * bk.max_diag(st)
    x = np.random.default_rng(seed).standard_normal(len(st.g))
    x /= math.sqrt(bk.dot(x, x))
    p = None
    rho = math.inf
    for _ in range(ESCAPE_LOBPCG_ITERATIONS):
        Hx = bk.hess_matvec(st, x)
        rho = bk.dot(x, Hx)
        if rho < thr:
            return x, rho
        w = precond(Hx - rho * x)
        Q = []
        for b in [x, w] + ([p] if p is not None else []):
            q = b.copy()
            for u in Q:
                q -= bk.dot(q, u) * u
            nq = math.sqrt(bk.dot(q, q))
            if nq > 1e-10:
                Q.append(q / nq)
        HQ = [bk.hess_matvec(st, q) for q in Q]
        G = np.array([[bk.dot(a, b) for b in HQ] for a in Q])
        _, V = sla.eigh(0.5 * (G + G.T))
        xn = sum(float(c) * q for c, q in zip(V[:, 0], Q))
        p = xn - bk.dot(xn, x) * x
        x = xn / math.sqrt(bk.dot(xn, xn))
    return None


def escape(bk, st, nc):
    """A step out of the saddle ``st`` (``descend_along``)."""
    return descend_along(bk, st, nc)


def descend_along(bk, st, nc):
    """A step from ``st`` along the negative-curvature direction ``nc`` = (v, q),
    of either sign, as long as the strain cap allows, halved until the energy falls beyond
    its round-off and by at least 1e-4 of the quadratic model's prediction (the model falls
    along v: g.v ~ 0, v.H v < 0). Returns the new state, or None."""
    v, q = nc
    gv = bk.dot(st.g, v)
    if gv > 0:
        v, gv = -v, -gv
    tau = to_boundary(bk, st, np.zeros_like(v), v, bk.max_strain)
    vmax = bk.max_abs(v)
    lmin = bk.all_min(float(st.l.min()) if len(st.l) else math.inf)
    noise = 1e3 * np.finfo(float).eps * abs(st.E)
    for _ in range(60):
        best = None                       # (E, sign[, state]) of the better acceptable trial
        for sgn in (1.0, -1.0):
            if best is not None:          # one trial's arrays beside st's, not two
                best = best[:2]
            pred = -(sgn * tau * gv + 0.5 * q * tau * tau)
            sy = bk.evaluate(bk.moved(st, sgn * tau * v))
            if sy.E < st.E - noise and st.E - sy.E >= 1e-4 * pred and (
                    best is None or sy.E < best[0]):
                best = (sy.E, sgn, sy)
            sy = None
        if best is not None:
            return best[2] if len(best) == 3 else bk.evaluate(bk.moved(st, best[1] * tau * v))
        tau *= 0.5
        if tau * vmax < 1e-12 * lmin:
            break
    return None


# -- the method -----------------------------------------------------------------------------
@dataclass(frozen=True)
class Minimum:
    """A certified minimum in the internal gauge: the backend's state there, the Newton
    iterations, the energy after each accepted step, the saddle escapes taken."""
    state: object
    iterations: int
    history: tuple
    escapes: int


def minimise(bk, X0, gtol: float, max_iterations: int, certificate: Certificate,
             max_escapes: int = MAX_ESCAPES, per_spring: bool = True) -> Minimum:
    """Trust-region Newton from X0 (module docstring). Raises ConvergenceError when no
    certified minimum is reached in ``max_iterations`` steps, at a mechanism (a singular
    Hessian) or at a saddle after ``max_escapes`` escapes."""
    st = bk.evaluate(X0)
    history = [st.E]
    mu_rho = 0.0
    newton_ok = True
    last = None            # kind of the last accepted step: "H", "C"; None at the start
    escapes = 0
    indefinite = 0         # PSD-model steps in a row taken where the Newton step was not
    stalled = []           # max|g| before each of them
    prev_blocks = None
    # the previous state's blocks, for a targeted certificate margin only (3 S floats)
    keep_prev = certificate.gamma0 > 0
    for it in range(max_iterations + 1):
        gnorm = bk.max_abs(st.g)
        # at gtol after an LM step, one Newton step polishes the answer (if admitted and
        # taken; otherwise the LM answer stands)
        polish = gnorm <= gtol and last == "C" and newton_ok and it < max_iterations
        if gnorm <= gtol and not polish:
            if certificate.certify(bk, st, prev_blocks, per_spring=per_spring):
                return Minimum(st, it, tuple(history), escapes)
            nc = (bk.negative_curvature(st)
                  if escapes < max_escapes and it < max_iterations else None)
            esc = None if nc is None else escape(bk, st, nc)
            if esc is None:
                more = (f" (still a saddle after {escapes} escapes, the cap)"
                        if escapes >= max_escapes > 0 else
                        f" ({escapes} saddle escapes before)" if escapes else "")
                raise ConvergenceError(
                    f"stationary point after {it} Newton steps (max |dE/dx| = {gnorm:.2e} N) "
                    "is not a minimum: the reduced Hessian is not positive definite (a "
                    "saddle, or a floppy mechanism such as a module held by a single shared "
                    "node)" + more)
            escapes += 1
            prev_blocks = st.blocks if keep_prev else None
            st, esc = esc, None
            history.append(st.E)
            mu_rho, newton_ok, last = MU_FIRST, False, "C"
            continue
        if it == max_iterations:
            break
        if (indefinite >= NC_AFTER and not polish
                and gnorm >= NC_PROGRESS * stalled[-NC_AFTER]):
            # several PSD-model steps in a row where H is indefinite (a snap-through): a
            # step along H's negative curvature, as from a saddle
            indefinite = 0
            nc = bk.negative_curvature(st)
            esc = None if nc is None else descend_along(bk, st, nc)
            if esc is not None:
                prev_blocks = st.blocks if keep_prev else None
                st, esc = esc, None
                history.append(st.E)
                mu_rho, newton_ok, last = 0.0, True, "C"
                continue
        step = _step(bk, st, gnorm, newton_ok, mu_rho, polish, it)
        if step is None:            # the polishing Newton step was not taken
            newton_ok = False
            continue
        sy, kind, mu, rho = step
        del step
        indefinite = indefinite + 1 if kind == "C" and newton_ok else 0
        stalled = stalled[-NC_AFTER:] + [gnorm] if indefinite else []
        if kind == "C":
            if rho > RHO_GOOD:
                mu_rho = mu / 4 if mu / 4 >= MU_MIN else 0.0
            elif rho < RHO_POOR:
                mu_rho = max(4 * mu, MU_FIRST)
            else:
                mu_rho = mu
            newton_ok = mu == 0.0 and rho > RHO_GOOD
        else:
            newton_ok = rho > RHO_POOR
        last = kind
        prev_blocks = st.blocks if keep_prev else None
        st, sy = sy, None        # no second reference: a later step frees the old state
        history.append(st.E)
    raise ConvergenceError(f"no convergence in {max_iterations} Newton steps "
                           f"(max |dE/dx| = {gnorm:.2e} N > gtol = {gtol:g} N)")


def _step(bk, st, gnorm: float, newton_ok: bool, mu: float, polish: bool, it: int):
    """One accepted step from st: (new state, kind "H" | "C", mu, rho); None when
    ``polish`` and the Newton step is not admitted or not taken."""
    scale = bk.diag_scale(st) or 1.0
    lc = bk.capped_lengths(st)
    lmin = bk.all_min(float(lc.min()) if len(lc) else math.inf)
    b = -st.g
    eps = np.finfo(float).eps
    kind = "H" if newton_ok else "C"
    for _ in range(MAX_TRIALS):
        p = _solve(bk, st, kind, 0.0 if kind == "H" else mu, scale, b, cg_rtol(gnorm))
        if p is None:
            if polish:
                return None
            if kind == "H":               # H is not positive definite: the PSD model
                kind = "C"
            else:                         # C (nearly) singular: damped
                mu = max(4 * mu, MU_FIRST)
                if mu > MU_MAX:
                    break
            continue
        if not within(bk, st, p, bk.max_strain, lmin):
            # the trust region in spring strain: the step shortened to its boundary
            p = to_boundary(bk, st, np.zeros_like(p), p, bk.max_strain) * p
        Hp = bk.hess_matvec(st, p)
        pred = -(bk.dot(st.g, p) + 0.5 * bk.dot(p, Hp))
        del Hp
        sy = None                         # a rejected trial's arrays, before the next's
        sy = bk.evaluate(bk.moved(st, p))
        noise = 1e3 * eps * abs(st.E)     # summation round-off of E over many springs
        if pred <= noise or abs(st.E - sy.E) <= noise:
            # energy differences are round-off (the last steps, or E ~ 1e7 on big sheets):
            # accept if E does not rise beyond it and the gradient shrinks
            rho = 1.0 if sy.E <= st.E + noise and bk.max_abs(sy.g) < gnorm else -1.0
        else:
            rho = (st.E - sy.E) / pred
        if rho > RHO_ACCEPT:
            return sy, kind, mu, rho
        if polish:
            return None
        if kind == "H":
            kind = "C"
        else:
            mu = max(4 * mu, MU_FIRST)
            if mu > MU_MAX:
                break
    raise ConvergenceError(f"no acceptable step at Newton step {it} "
                           f"(max |dE/dx| = {gnorm:.2e} N)")
