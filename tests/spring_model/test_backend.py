"""The sparse Cholesky backend: an installed scikit-sparse must be the one the fast solver
uses (scikit-sparse 0.5 changed its API; the solver then fell back to SuperLU silently)."""
import importlib.metadata

from spring_model.solvers import HAVE_CHOLMOD


def test_installed_scikit_sparse_is_used():
    try:
        version = importlib.metadata.version("scikit-sparse")
    except importlib.metadata.PackageNotFoundError:
        assert not HAVE_CHOLMOD
        return
    assert HAVE_CHOLMOD, (f"scikit-sparse {version} is installed but the fast solver cannot "
                          "use it (expected < 0.5, see scripts/setup.sh)")
