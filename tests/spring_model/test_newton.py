"""The Newton core's pieces against closed forms: CG, the strain trust region's boundary,
the certificate's margin blocks and cover test."""
import numpy as np
import pytest

from spring_model import newton


class _Serial:
    """The reductions of one process (``newton.Backend``'s global operations)."""
    max_strain = 0.5

    @staticmethod
    def dot(a, b):
        return float(a @ b)

    @staticmethod
    def max_abs(v):
        return float(np.abs(v).max())

    all_min = all_max = staticmethod(lambda v: v)
    all_true = staticmethod(bool)


def test_pcg_solves_an_spd_system_and_reports_negative_curvature():
    rng = np.random.default_rng(0)
    Q = np.linalg.qr(rng.standard_normal((30, 30)))[0]
    A = Q @ np.diag(np.linspace(0.1, 10.0, 30)) @ Q.T
    b = rng.standard_normal(30)
    jacobi = 1.0 / np.diag(A)
    x, status, its = newton.pcg(lambda v: A @ v, lambda r: jacobi * r, b, np.dot, 1e-12, 200)
    assert status == "converged" and its <= 60
    assert np.allclose(x, np.linalg.solve(A, b), rtol=0, atol=1e-10)
    B = np.diag(np.r_[np.ones(5), -1.0])        # indefinite, and b along the negative axis
    _, status, _ = newton.pcg(lambda v: B @ v, lambda r: r, np.eye(6)[5], np.dot, 1e-12, 50)
    assert status == "negative curvature"


class _OneSpring(_Serial):
    """One capped spring between a fixed node at 0 and a free node at (l, 0)."""

    def __init__(self, l):
        self.l = l

    def spring_change(self, p):
        return np.array([[p[0]], [p[1]]])

    def capped_lengths(self, st):
        return np.array([self.l])


def test_strain_boundary_is_the_root_of_the_quadratic():
    # |a + tau b| = delta l with a = 0: tau = delta l / |b|; with a = (1, 0), b = (0, 1):
    # 1 + tau^2 = (delta l)^2.
    bk = _OneSpring(10.0)
    tau = newton.to_boundary(bk, None, np.zeros(2), np.array([3.0, 4.0]), 0.5)
    assert tau == np.float64(1.0)
    tau = newton.to_boundary(bk, None, np.array([1.0, 0.0]), np.array([0.0, 1.0]), 0.5)
    assert np.isclose(tau, np.sqrt(25.0 - 1.0))
    assert newton.strain(bk, None, np.array([3.0, 4.0])) == 0.5


def test_margin_blocks_are_psd_and_cover_only_psd_changes():
    rng = np.random.default_rng(1)
    S = 50
    k = rng.uniform(0.5, 5.0, S)
    th = rng.uniform(0, np.pi, S)
    nx, ny = np.cos(th), np.sin(th)
    D = rng.standard_normal(3 * S)
    for kw in ({"margin": 1.0, "gamma": 2.0}, {"margin": 0.0, "gamma": 2.0, "D": D}):
        T = newton.margins(k, nx, ny, **kw)
        a, b, c = T[:S], T[S:2 * S], T[2 * S:]
        assert (a >= 0).all() and (c >= 0).all() and (a * c - b * b >= -1e-12).all()
    # uniform: k (0.01 I + 0.09 n n^T), so the axial entry along n is 0.1 k
    T = newton.margins(k, nx, ny, margin=1.0, gamma=2.0)
    axial = T[:S] * nx * nx + 2 * T[S:2 * S] * nx * ny + T[2 * S:] * ny * ny
    assert np.allclose(axial, newton.MARGIN_AXIAL * k)
    # targeted: every block of T - gamma |D| is PSD (|D| the 2 x 2 absolute value)
    T = newton.margins(k, nx, ny, margin=0.0, gamma=2.0, D=D)
    for e in range(S):
        De = np.array([[D[e], D[S + e]], [D[S + e], D[2 * S + e]]])
        w, V = np.linalg.eigh(De)
        Te = np.array([[T[e], T[S + e]], [T[S + e], T[2 * S + e]]])
        assert np.linalg.eigvalsh(Te - 2.0 * (V * np.abs(w)) @ V.T).min() >= -1e-12
    bk = _Serial()
    blocks = rng.uniform(1, 2, 3 * S)
    blocks[S:2 * S] = 0.0
    assert newton.covers(bk, blocks, blocks)
    more = blocks.copy()
    more[:S] += 0.1
    assert newton.covers(bk, more, blocks)
    less = blocks.copy()
    less[3] -= 1e-3
    assert not newton.covers(bk, less, blocks)
    assert not newton.covers(bk, blocks, None)


def test_minimise_returns_only_below_gtol_measured_independently():
    """The stopping rule max |dE/dx| <= gtol, measured with physics.gradient over the
    internal gauge's unknowns. The start is a minimum moved by a seeded 1e-3 mm, and gtol is
    a quarter of the start's gradient: a rule looser by 4x or more would return the start."""
    from spring_model import default_params, network_for, physics, solve_equilibrium
    from spring_model.gauge import far_node, internal_fixed_dofs, to_internal
    from spring_model.layout import hex7
    from spring_model.solvers import FastSolver
    p = default_params()
    lv = np.array([0.5, 1.0, 0.3, 0.5, 0.5, 0.5, 0.2])
    net = network_for(hex7(), p, lv, sleeve=True)
    ws = FastSolver(net)
    r = solve_equilibrium(net, lv, p, workspace=ws)
    sc = physics.spring_constants(net, lv, p, boundary_active=r.boundary_active)
    # the public answer: its reported gradient is the physics' one and meets gtol
    g_pub = physics.gradient(r.x, net, sc).reshape(-1)[physics.free_dofs(net)]
    assert np.abs(g_pub).max() == pytest.approx(r.gradient_norm, rel=1e-6, abs=1e-15)
    assert r.converged and r.gradient_norm <= p.solver.gtol
    far = far_node(net)
    free = np.setdiff1d(np.arange(2 * net.n_nodes), internal_fixed_dofs(net, far))
    x0 = to_internal(r.x, net, far).reshape(-1)
    x0[free] += 1e-3 * np.random.default_rng(5).standard_normal(len(free))
    x0 = x0.reshape(-1, 2)
    g0 = np.abs(physics.gradient(x0, net, sc).reshape(-1)[free]).max()
    gtol = g0 / 4
    assert gtol > 100 * p.solver.gtol           # far above the answer's own gradient
    x, _, iterations, _, _ = ws.minimise(x0, sc, gtol, 50)
    g = physics.gradient(x, net, sc).reshape(-1)[free]
    assert iterations >= 1
    assert np.abs(g).max() <= gtol, (np.abs(g).max(), gtol)


@pytest.mark.filterwarnings("ignore:equilibrium outside the model's regime")
@pytest.mark.parametrize("backend", ["fast", "petsc"])
def test_one_state_alive_when_the_next_is_evaluated(backend, monkeypatch):
    """Peak memory: when the core evaluates a trial point (a Newton or PSD-model step, a
    step along negative curvature of either sign), no state but the current one is alive
    (a state holds ~10 spring-sized arrays: at 1e6 modules ~1 GB each). The sheet (500
    modules, seeded levels in [0, 1], out of the model's regime) takes rejected trials and
    curvature steps."""
    import gc
    from spring_model import default_params, network_for, solve_equilibrium
    from spring_model.layout import square_sheet
    if backend == "petsc":
        pytest.importorskip("petsc4py")
        from spring_model import distributed as mod
    else:
        from spring_model import solvers as mod
    p = default_params()
    lay = square_sheet(500)
    lv = np.random.default_rng(0).uniform(0.0, 1.0, lay.n_modules)
    net = network_for(lay, p, lv)
    live, curvature = [], [0]
    evaluate, descend = mod.DistributedSolver.evaluate if backend == "petsc" else \
        mod.FastSolver.evaluate, newton.descend_along

    def counted(self, X):
        live.append(sum(type(o) is mod._State for o in gc.get_objects()))
        return evaluate(self, X)

    def counted_descend(*a, **k):
        curvature[0] += 1
        return descend(*a, **k)
    cls = mod.DistributedSolver if backend == "petsc" else mod.FastSolver
    monkeypatch.setattr(cls, "evaluate", counted)
    monkeypatch.setattr(newton, "descend_along", counted_descend)
    if backend == "petsc":
        ws = mod.DistributedSolver(net, mod.self_comm())
        from spring_model.equilibrium import solve_equilibrium_distributed
        r = solve_equilibrium_distributed(net, lv, p, workspace=ws)
    else:
        r = solve_equilibrium(net, lv, p, workspace=mod.FastSolver(net))
    assert r.converged
    assert curvature[0] >= 1 and len(live) > r.iterations + 1   # curvature steps, rejections
    assert max(live) == 1, max(live)
