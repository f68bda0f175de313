"""The simulated base, the fitted model (effects, refitted parameters, the structural term)
and its leave-one-trial-out fits."""
from __future__ import annotations

import itertools
import math
import warnings
from dataclasses import dataclass, replace

import numpy as np
from scipy.optimize import least_squares

from spring_model.errors import InputError

from .. import effects as fx
from .. import refit as rf
from ..logs import R0_SECONDS
from .data import Data, _at_grid, at_data
from .rules import MIN_PRIOR_NOISE, SCORE_FROM_S


def simulate_base(protocol, params, channels) -> tuple:
    """Run the protocol once; returns (SimBase, raw outputs (T, C), active module)."""
    from spring_model.actuation import simulate
    from spring_model.network import network_for
    from spring_model.protocol import check_protocol
    layout = check_protocol(protocol)
    for m, s in channels:
        if m >= layout.n_modules:
            raise InputError(f"data: module {m}: expected 0..{layout.n_modules - 1} for "
                             f"protocol {protocol.name}")
    s0 = protocol.levels(layout, params)
    net = network_for(layout, params, s0, sleeve=protocol.sleeve)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        log = simulate(net, params, s0, protocol.schedule(layout.n_modules),
                       protocol.duration_s)
    t = log.time
    out = np.column_stack([log.output[:, m, s] for m, s in channels])
    rest = t <= R0_SECONDS + 1e-9
    d = out - out[rest].mean(axis=0)
    events = tuple(sorted({float(c[0]) for c in protocol.commands}))
    active = int(protocol.commands[0][1]) if protocol.commands else -1
    dt = params.actuation.dt
    span = params.module.r_max - params.module.r_min
    if active >= 0:
        tab = fx.leak_table(t, log.levels[:, active], out, protocol.commands, active,
                            params.module.inflation_rate / span * dt,
                            params.module.deflation_rate / span * dt)
    else:
        tab = np.zeros((len(fx.LEAK_GRID),) + out.shape)
    lv_tab = (fx.leak_levels_table(t, log.levels[:, active], protocol.commands, active,
                                   params.module.inflation_rate / span * dt,
                                   params.module.deflation_rate / span * dt)
              if active >= 0 else None)
    base = fx.SimBase(t=t, d=d, channels=tuple(channels), events=events, leak_table=tab,
                      dt=dt, level=log.levels[:, active] if active >= 0 else None,
                      leak_levels=lv_tab)
    return base, out, active


# --- fitting ---------------------------------------------------------------------------

@dataclass(frozen=True)
class Fit:
    effects: tuple     # effect, refitted-parameter and STRUCTURE names
    scale: float
    params: dict       # name -> np.ndarray (a refitted parameter: [theta = log factor])
    cost: float
    x: np.ndarray
    mode: str | None = None   # the compression reading (None: the parameter file's)
    struct: np.ndarray | None = None   # (C, STRUCT_DEGREE + 1) STRUCTURE coefficients:
                                       # b_cp [% of R0], then w [% of R0 / sim unit] (the
                                       # same in every row)


# --- the quasi-static structural term: fixed in code before its validation run ----------
STRUCTURE = "structure"
STRUCT_DEGREE = 2     # q_c(t) = sum_p b_cp u(t)**p, u = active level - its level at rest:
                      # a per-channel quadratic in the level state [% of R0]; u is the leaked
                      # level when the set has a leak, and q goes through the relaxation
                      # (a linear filter) when the set has one: the term is a correction of
                      # the output as a function of the level, before the sensor path. The
                      # term is orthogonal to the global scale's direction (d of all channels
                      # stacked) over the training samples: q = sum_p b_cp phi_p - w d, so
                      # the scale stays what the rest of the model gives

ORDER = rf.REFIT_PARAMS + (STRUCTURE,) + fx.NAMES      # names in a fitted set, in this order
SENSOR_PATH = ("hysteresis", "gain")   # with one of these in the set, the term corrects the
                                       # output the sensor reads: y = N[s g R(H(d + leak +
                                       # q / s))]; otherwise q is added after (the same model
                                       # when the path is linear)
PATH_ITERATIONS = 2   # the play's switching pattern held, the term is affine in its
                      # coefficients: solve, update the pattern, at most this many times
PATH_RTOL = 1e-6      # ... or until a step lowers the cost by less than this fraction


def on_sensor_path(effects) -> bool:
    """Whether the structural term in ``effects`` goes through the play or the gain."""
    return STRUCTURE in effects and any(e in effects for e in SENSOR_PATH)


def mirror_groups(protocol, channels) -> tuple:
    """The structural term's coefficient groups tied by the cluster's mirror symmetry: with
    the listener's sensor f facing the active module (the first command's), sensors j and
    (2 f - j) mod 6 of the listener are mirror images across the line joining the two
    centres (hex7: 1 and 5, 2 and 4 when 0 faces); every other channel its own group.
    Exact only for a layout and sleeve symmetric about that line."""
    from spring_model.protocol import check_protocol
    layout = check_protocol(protocol)
    L = protocol.listener
    active = int(protocol.commands[0][1]) if protocol.commands else -1
    hits = [j for j in range(6) if layout.neighbour[L, j] == active] if active >= 0 else []
    keys = []
    for m, j in channels:
        if m == L and hits:
            f = hits[0]
            keys.append((m, min(j, (2 * f - j) % 6)))
        else:
            keys.append((m, j))
    order = {k: i for i, k in enumerate(dict.fromkeys(keys))}
    return tuple(order[k] for k in keys)


def _safe_scale(s: float) -> float:
    return s if abs(s) > 1e-12 else math.copysign(1e-12, s if s != 0 else 1.0)


def level_basis(base: fx.SimBase, level=None, relaxation=None) -> np.ndarray | None:
    """(T, STRUCT_DEGREE) u**p on the simulation grid, u the active module's level (``level``,
    default the simulated one) minus the simulated level's mean over t <= 5 s, through the
    relaxation (g, tau) when given; None without an active module."""
    if base.level is None:
        return None
    lv = base.level if level is None else level
    u = lv - base.level[base.rest].mean()
    phi = np.column_stack([u ** p for p in range(1, STRUCT_DEGREE + 1)])
    if relaxation is not None:
        phi = fx.prony(phi, base.dt, [tuple(relaxation)])
    return phi - phi[base.rest].mean(axis=0)


def _param_entries(sens) -> dict:
    """Catalogue entries of the refittable parameters: theta = log factor, signed (its sign
    must agree across folds), bounds rf.FACTOR_BOUNDS; compression has no continuous
    parameter (a discrete choice among the other readings, made by each fit)."""
    if sens is None:
        return {}
    lo, hi = (math.log(b) for b in rf.FACTOR_BOUNDS)
    out = {n: fx.Effect(n, ("log_factor",), (lo,), (hi,), ((0.0,),), signed=0)
           for n in sens.refittable if n != "compression"}
    if "compression" in sens.refittable:
        out["compression"] = fx.Effect("compression", (), (), (), ((),))
    return out


class Model:
    """Fits effect sets on trial subsets, cached by (effect set, training trials)."""

    def __init__(self, base: fx.SimBase, data: Data, sigma: float, scale0: float,
                 sens: rf.Sensitivity | None = None, tie=None):
        self.base, self.data = base, data
        self.sens = sens
        # the structural term's coefficient group of each channel (``tie``; default: one
        # group per channel); channels in a group share their coefficients
        self.group = (np.arange(len(data.channels)) if tie is None
                      else np.asarray(tie, dtype=int))
        self.n_groups = int(self.group.max()) + 1 if len(self.group) else 0
        self.cat = {**fx.catalogue(data.channels), **_param_entries(sens)}
        self.prior_sigma = max(sigma, MIN_PRIOR_NOISE)
        self.scale0 = scale0
        self.cache = {}
        self.phi = level_basis(base)
        if self.phi is not None:        # no nonlinear parameter: solved in closed form
            self.cat[STRUCTURE] = fx.Effect(STRUCTURE, (), (), (), ((),))
            self.phi_k = [_at_grid(self.phi, data, k) for k in range(len(data.trials))]
            self._nominal = {}     # train trials -> (channel, nominal basis, its Gram)

    def base_for(self, effects, x, mode=None, raw=None) -> fx.SimBase:
        """The SimBase with d from the refitted parameters in ``effects`` (theta in x) and
        reading ``mode``; ``raw`` (T, C) replaces the expansion (a re-simulation)."""
        _, p = self._unpack(effects, x)
        th = {n: float(p[n][0]) for n in effects if n in rf.REFIT_PARAMS and n != "compression"}
        if raw is None:
            if self.sens is None or (not th and mode in (None, self.sens.mode0)):
                return self.base
            raw = self.sens.raw(th, mode)
        d = raw - raw[self.base.rest].mean(axis=0)
        if "leak" in effects and self.base.leak_levels is not None:
            # the leak read off the refitted base's own ramp (LEAK_ON_REFIT)
            return replace(self.base, d=d, leak_out=raw)
        return replace(self.base, d=d)

    def _unpack(self, effects, x):
        out, i = {}, 1
        for e in effects:
            n = len(self.cat[e].names)
            out[e] = x[i:i + n]
            i += n
        return x[0], out

    def predict(self, effects, x, mode=None, raw=None, struct=None, base=None):
        """Model (T, C) [% of R0]; ``struct``: the STRUCTURE coefficients (Fit.struct),
        required when STRUCTURE is in ``effects``; ``base``: ``base_for``'s result when at
        hand."""
        scale, p = self._unpack(effects, x)
        base = self.base_for(effects, x, mode, raw) if base is None else base
        pe = {e: v for e, v in p.items() if e in fx.NAMES}
        if on_sensor_path(effects):
            q = self.structure_term(struct, effects, x, d=base.d)
            return fx.predict(base, scale, pe, self.cat, pre=q / _safe_scale(scale))
        y = fx.predict(base, scale, pe, self.cat)
        if STRUCTURE in effects:
            y = y + self.structure_term(struct, effects, x, d=base.d)
        return y

    def predict_fit(self, fit: Fit, raw=None):
        return self.predict(fit.effects, fit.x, fit.mode, raw, fit.struct)

    def struct_basis(self, effects, x):
        """(T, P) the STRUCTURE basis for the set ``effects`` at x: the level basis at the
        leaked level (leak in the set) and through the relaxation (relaxation in the set;
        not when the term goes through the sensor path, where the relaxation follows)."""
        relax = "relaxation" in effects and not on_sensor_path(effects)
        if "leak" not in effects and not relax:
            return self.phi
        _, p = self._unpack(effects, x)
        lv = fx.leak_level(self.base, p["leak"][0]) if "leak" in effects else None
        return level_basis(self.base, lv, p["relaxation"] if relax else None)

    def structure_term(self, struct, effects, x, mode=None, raw=None, nominal=False, d=None):
        """(T, C) q_c(t) = sum_p b_cp phi_p(t) - w d_c(t) for coefficients ``struct``
        (C, P + 1) (Fit.struct), d of the set's base (``base_for``, or ``d``); ``nominal``:
        phi at the simulated level, without the leak and the relaxation (the quasi-static
        part)."""
        d = self.base_for(effects, x, mode, raw).d if d is None else d
        phi = self.phi if nominal else self.struct_basis(effects, x)
        return phi @ struct[:, :-1].T - struct[0, -1] * d

    def _gram(self, F, ch) -> np.ndarray:
        """(C P, C P) the block-diagonal Gram matrix of the level basis F (N, P) at samples
        of channels ch (N,): block c = sum over channel c's samples of F F^T."""
        C, P = self.n_groups, STRUCT_DEGREE      # blocks: coefficient groups
        G = np.zeros((C * P, C * P))
        for p in range(P):
            for q in range(p, P):
                v = np.bincount(ch, weights=F[:, p] * F[:, q], minlength=C)
                G[np.arange(C) * P + p, np.arange(C) * P + q] = v
                G[np.arange(C) * P + q, np.arange(C) * P + p] = v
        return G

    def _project(self, effects, x, train, res, d):
        """Variable projection of STRUCTURE: the least-squares coefficients of the level
        basis (one block of columns per channel, B), made orthogonal to the stacked d (the
        set's simulated trace, D) over the training samples, in closed form. With
        Bo = B - D w^T, w = B^T D / D.D, the normal equations are
        (B^T B - g g^T / D.D) b = -(B^T r - g D.r / D.D), g = B^T D: B^T B is block-diagonal
        and every product is a per-channel sum, so B is never formed. Returns the projected
        residuals r + Bo b and Fit.struct."""
        C, P = self.n_groups, STRUCT_DEGREE      # blocks: coefficient groups
        key = tuple(train)
        if key not in self._nominal:          # per training set: samples' groups, nominal
            ch = self.group[np.concatenate([self.data.ch[k] for k in train])]   # basis, Gram
            F0 = np.concatenate([self.phi_k[k] for k in train])
            self._nominal[key] = (ch, F0, self._gram(F0, ch))
        ch, F, G = self._nominal[key]
        phi = self.struct_basis(effects, x)
        if phi is not self.phi:        # the leaked or relaxed basis of this evaluation
            F = np.concatenate([_at_grid(phi, self.data, k) for k in train])
            G = self._gram(F, ch)
        D = np.concatenate([at_data(d, self.data, k) for k in train])
        r = np.concatenate(res)

        def per_channel(v):            # (N,) -> (C P,): sum_(i in c) F_ip v_i
            return np.column_stack([np.bincount(ch, weights=F[:, p] * v, minlength=C)
                                    for p in range(P)]).reshape(-1)
        g, Br, DD = per_channel(D), per_channel(r), float(D @ D)
        wv = g / DD if DD > 0 else np.zeros(C * P)
        M = G - np.outer(g, wv)
        b = -np.linalg.lstsq(M, Br - wv * float(D @ r), rcond=None)[0]
        bm = b.reshape(C, P)
        r = r + np.einsum("np,np->n", F, bm[ch]) - D * float(wv @ b)
        coef = np.column_stack([bm[self.group], np.full(len(self.group), float(wv @ b))])
        cuts = np.cumsum([len(x_) for x_ in res])[:-1]
        return list(np.split(r, cuts)), coef

    def _project_path(self, effects, x, train, base, mode):
        """The structural term through the sensor path (``on_sensor_path``): the output
        read is s g R(H(x0 + q / s)) + drift + transient, N[.], x0 = d + leak, q = phi b - w d,
        w making q orthogonal to the stacked d over the training samples, phi at the leaked
        level. With the play's pattern k held (``fx.play_slips``), the model is affine in b:
        m(b) = m_k + sum_j b_j L_k(phi_j - wv_j d), L_k(v) = N[g R(v[k])]; solved by least
        squares (a Gauss-Newton step, halved up to 3 times until the model's own cost
        falls), the pattern updated, at most PATH_ITERATIONS times; with a gain alone the
        path is linear and one solve is exact. Returns the residuals of the model at the
        last b (``predict``'s own arithmetic) and Fit.struct."""
        C, P = len(self.data.channels), STRUCT_DEGREE
        K, grp = self.n_groups, self.group            # coefficient groups
        scale, p = self._unpack(effects, x)
        s = _safe_scale(scale)
        pe = {e: v for e, v in p.items() if e in fx.NAMES}
        lv = fx.leak_level(self.base, p["leak"][0]) if "leak" in effects else None
        phi = self.phi if lv is None else level_basis(self.base, lv)
        d = base.d
        x0 = d + fx.leak_signal(base, p["leak"][0]) if "leak" in effects else d
        ch = np.concatenate([self.data.ch[k] for k in train])
        F = (np.concatenate([self.phi_k[k] for k in train]) if lv is None else
             np.concatenate([_at_grid(phi, self.data, k) for k in train]))
        D = np.concatenate([at_data(d, self.data, k) for k in train])
        y = np.concatenate([self.data.y[k] for k in train])
        g = np.column_stack([np.bincount(grp[ch], weights=F[:, j] * D, minlength=K)
                             for j in range(P)]).reshape(-1)
        DD = float(D @ D)
        wv = g / DD if DD > 0 else np.zeros(K * P)
        width = (fx.hysteresis_width(base, p["hysteresis"][0]) if "hysteresis" in effects
                 else None)
        gain = np.asarray(p["gain"]) if "gain" in effects else np.ones(C)
        relax = [tuple(p["relaxation"])] if "relaxation" in effects else []
        rest = base.rest

        samp = []                       # per training trial: grid row, channel, weight
        for k in train:
            fi, wk = self.data.fi[k], self.data.w[k]
            samp.append((fi // C, fi % C, wk))
        jj = np.concatenate([a for a, _, _ in samp])
        cc = np.concatenate([b_ for _, b_, _ in samp])
        ww = np.concatenate([w_ for _, _, w_ in samp])[:, None]
        jn = np.minimum(jj + 1, len(phi) - 1)
        cols = grp[cc][:, None] * P + np.arange(P)[None, :]      # (N, P) columns of A
        rows = np.arange(len(jj))[:, None]

        def lin(v):                     # L_k(v) for v (T, K, C) -> (T, K, C) on the grid
            if kk is not None:
                v = np.take_along_axis(v, kk[:, None, :], axis=0)
            T_, K_, _ = v.shape
            if relax:
                v = fx.prony(v.reshape(T_, K_ * C), base.dt, relax).reshape(T_, K_, C)
            v = v * gain[None, None, :]
            return v - v[rest].mean(axis=0)

        def at_samples(v):              # (T, K, C) -> (N, K): each sample's own channel
            return (1 - ww) * v[jj, :, cc] + ww * v[jn, :, cc]
        phi3 = np.repeat(phi[:, :, None], C, axis=2)           # (T, P, C)

        def coef_of(b):
            return np.column_stack([b.reshape(K, P)[grp], np.full(C, float(wv @ b))])

        def actual(b):                  # residuals of the model itself, at coefficients b
            m = self.predict(effects, x, mode, struct=coef_of(b), base=base)
            return [at_data(m, self.data, k) - self.data.y[k] for k in train]

        def cost(res):
            return float(sum(r_ @ r_ for r_ in res))
        b = np.zeros(K * P)
        kk, full_step = None, False
        res_b = actual(b) if width is not None else None
        for _ in range(PATH_ITERATIONS):
            q = phi @ b.reshape(K, P)[grp].T - float(wv @ b) * d
            if width is not None:
                k_prev = kk
                hx, kk = fx.play_slips(x0 + q / s, width)
                if full_step and np.array_equal(kk, k_prev):
                    break               # b is the exact solve for its own pattern
                base_in = hx - np.take_along_axis(q, kk, axis=0) / s    # H_k(x0)
            else:
                base_in = x0
            m0 = fx.after_play(base, scale, pe, base_in)
            r0 = np.concatenate([at_data(m0, self.data, k) for k in train]) - y
            A = np.zeros((len(jj), K * P))
            A[rows, cols] = at_samples(lin(phi3))
            M = A - np.outer(at_samples(lin(d[:, None, :]))[:, 0], wv)
            b_new = -np.linalg.lstsq(M.T @ M, M.T @ r0, rcond=None)[0]
            if width is None:           # a linear path: exact in one solve
                b = b_new
                break
            # Gauss-Newton on the pattern held, with backtracking on the model itself
            c0, step, moved = cost(res_b), 1.0, False
            for _ in range(4):
                b_try = b + step * (b_new - b)
                res_try = actual(b_try)
                if cost(res_try) < c0:
                    b, res_b, moved, full_step = b_try, res_try, True, step == 1.0
                    break
                step *= 0.5
            if not moved or c0 - cost(res_b) < PATH_RTOL * c0:
                break
        if res_b is None:
            res_b = actual(b)
        return res_b, coef_of(b)

    def _residual(self, effects, train, mode=None):
        plain = tuple(e for e in effects if e != STRUCTURE)   # STRUCTURE has no x entry

        path = on_sensor_path(effects)

        def r(x, coef=False):
            base = self.base_for(effects, x, mode)
            cf = None
            if path:
                res, cf = self._project_path(effects, x, train, base, mode)
            else:
                m = self.predict(plain, x, mode, base=base)
                res = [at_data(m, self.data, k) - self.data.y[k] for k in train]
                if STRUCTURE in effects:
                    res, cf = self._project(effects, x, train, res, base.d)
            if coef:
                return cf
            if "gain" in effects:
                _, p = self._unpack(effects, x)
                res.append(self.prior_sigma * (p["gain"] - 1.0) / fx.GAIN_PRIOR_SD)
            return np.concatenate(res)
        return r

    def fit(self, effects, train, parent: Fit | None = None) -> Fit:
        effects = tuple(sorted(effects, key=ORDER.index))
        key = (effects, tuple(train))
        if key in self.cache:
            return self.cache[key]
        lo = [-np.inf] + [v for e in effects for v in self.cat[e].lower]
        hi = [np.inf] + [v for e in effects for v in self.cat[e].upper]
        starts = []
        new = [e for e in effects if parent is None or e not in parent.effects]
        base_x = {e: (parent.params[e] if parent is not None and e in parent.params else None)
                  for e in effects}
        s_start = parent.scale if parent is not None else self.scale0
        combos = itertools.product(*[self.cat[e].starts if e in new else (None,)
                                     for e in effects])
        for combo in combos:
            x = [s_start]
            for e, st in zip(effects, combo):
                x += list(st) if st is not None else list(base_x[e])
            starts.append(np.clip(np.array(x, float), lo, hi))
        if "compression" in effects and parent is not None and "compression" in parent.effects:
            modes = [parent.mode]         # the reading chosen when compression was added
        elif "compression" in effects:    # the discrete choice: every other reading
            modes = [m for m in rf.COMPRESSIONS if m != self.sens.mode0]
        else:
            modes = [None]
        best, best_mode, best_fun = None, None, None
        for mode in modes:
            fun = self._residual(effects, train, mode)
            for x0 in starts:
                x0 = _best_scale_start(fun, x0)
                res = least_squares(fun, x0, bounds=(lo, hi), x_scale="jac", max_nfev=200,
                                    diff_step=1e-4)
                if best is None or res.cost < best.cost:
                    best, best_mode, best_fun = res, mode, fun
        scale, p = self._unpack(effects, best.x)
        f = Fit(effects, float(scale), {e: np.array(v) for e, v in p.items()},
                float(best.cost), best.x, best_mode,
                best_fun(best.x, coef=True) if STRUCTURE in effects else None)
        self.cache[key] = f
        return f

    def heldout_residual(self, fit: Fit, k: int):
        """Model minus data at trial k's scored samples (t >= 5 s)."""
        m = self.predict_fit(fit)
        return (at_data(m, self.data, k) - self.data.y[k])[self.data.score[k]]

    def heldout_mse(self, fit: Fit, k: int) -> float:
        return float(np.mean(self.heldout_residual(fit, k) ** 2))


def _best_scale_start(fun, x0):
    """x0 with its scale (x0[0]) replaced by the least-squares scale given the rest: the
    residuals are affine in the scale, r = scale u + v. (From the parent's scale a
    fit could stop at a poor scale, e.g. at 0 when the bare simulator's best scale is
    negative under a wrong compression reading.)"""
    x1 = x0.copy()
    x1[0] = 0.0
    v = fun(x1)
    x1[0] = 1.0
    u = fun(x1) - v
    uu = float(u @ u)
    if uu > 0 and np.isfinite(uu):
        x1[0] = -float(u @ v) / uu
        return x1
    return x0


def loo_folds(trials):
    """[(training trials, held-out trial)], one fold per trial."""
    idx = range(len(trials))
    return [(tuple(j for j in idx if j != k), k) for k in idx]


def cv(model: Model, effects, folds, parents=None):
    """Fold fits and held-out MSEs for an effect set."""
    fits, mses = [], []
    for i, (train, test) in enumerate(folds):
        f = model.fit(effects, train, parents[i] if parents else None)
        fits.append(f)
        mses.append(model.heldout_mse(f, test))
    return fits, np.array(mses)


@dataclass(frozen=True)
class Setup:
    """What every stage of a diagnosis reads: the protocol and parameter file, the simulated
    base, the normalised data, the noise floor sigma [% of R0] and its bootstrap, the
    paper's scale, the windows, the sensitivity (None without refit) and the refittable
    names, the sensor classes (per channel and cls_of in channel order), the model and the
    leave-one-trial-out folds."""
    protocol: object
    params: object
    base: fx.SimBase
    data: Data
    sigma: float
    null: object
    scale: float
    windows: list
    sens: object
    pnames: tuple
    classes: dict
    cls_of: list
    model: Model
    folds: list
    all_trials: tuple


def verify_expansion(st: Setup, final: Fit, sel_par) -> tuple:
    """(raw re-simulated outputs or None, linearisation check record, refitted log factors):
    one re-simulation at the refitted mechanical parameters, against the expansion."""
    model, base = st.model, st.base
    th_final = {n: float(final.params[n][0]) for n in sel_par if n != "compression"}
    raw_sim, lin_check = None, {"resimulated": False, "rms_pct_of_R0": 0.0,
                                "max_abs_pct_of_R0": 0.0,
                                "note": "no mechanical parameter refitted: A and the "
                                        "compression reading are exact on the trajectory"}
    if any(n in rf.MECHANICAL for n in sel_par):
        pr = rf.with_params(st.params, {n: math.exp(v) for n, v in th_final.items()},
                            compression=final.mode)
        _, S, Cp, _ = rf.parts_trace(st.protocol, pr, st.data.channels)
        raw_sim = S + pr.sensor.A * Cp[pr.sensor.compression]
        lin = model.base_for(final.effects, final.x, final.mode).d
        rs = model.base_for(final.effects, final.x, final.mode, raw=raw_sim).d
        dif = (final.scale * (rs - lin))[base.t >= SCORE_FROM_S - 1e-9]
        lin_check = {"resimulated": True, "rms_pct_of_R0": float(np.sqrt(np.mean(dif ** 2))),
                     "max_abs_pct_of_R0": float(np.max(np.abs(dif))),
                     "note": "re-simulated traces at the refitted parameters minus the "
                             "second-order expansion, x the final scale, t >= 5 s"}
    return raw_sim, lin_check, th_final
