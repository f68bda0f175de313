"""The mirror-tied structural term: sensors that the cluster's mirror symmetry maps onto
each other share the term's coefficients."""
import numpy as np
import pytest

from comparisons import diagnose as dg
from comparisons.logs import parse_logs
from comparisons.surrogate import SurrogateSpec, make_surrogate
from spring_model.params import load_params
from spring_model.protocol import load_protocol

PARAMS = load_params(None)
PROTOCOL = load_protocol("validation7")
CHANNELS = tuple((0, j) for j in (0, 1, 2, 3, 5))


def test_mirror_groups_pair_the_listeners_mirror_sensors():
    assert dg.mirror_groups(PROTOCOL, CHANNELS) == (0, 1, 2, 3, 1)      # 1 and 5 share
    six = tuple((0, j) for j in range(6))
    assert dg.mirror_groups(PROTOCOL, six) == (0, 1, 2, 3, 2, 1)        # and 2 with 4
    assert dg.mirror_groups(load_protocol("rotate7"), six) == (0, 1, 2, 3, 2, 1)


def test_the_spring_base_is_mirror_symmetric():
    """The premise, from the simulation alone: d_1 = d_5 and d_2 = d_4 on validation7."""
    base, _, _ = dg.simulate_base(PROTOCOL, PARAMS, tuple((0, j) for j in range(6)))
    span = np.ptp(base.d, axis=0)
    assert np.abs(base.d[:, 1] - base.d[:, 5]).max() < 1e-5 * span[1]
    assert np.abs(base.d[:, 2] - base.d[:, 4]).max() < 1e-5 * span[2]


@pytest.fixture(scope="module")
def models():
    text, _ = make_surrogate(PROTOCOL, PARAMS, SurrogateSpec(effects=(), seed=5, noise=0.5))
    norm = dg.normalise(parse_logs(text, 7))
    base, _, _ = dg.simulate_base(PROTOCOL, PARAMS, norm.channels)
    data = dg.build_data(norm, base.t)
    tie = dg.mirror_groups(PROTOCOL, data.channels)
    return base, data, dg.Model(base, data, 0.5, 1.0), dg.Model(base, data, 0.5, 1.0, None, tie)


def test_tied_coefficients_are_shared(models):
    base, data, free, tied = models
    f = tied.fit((dg.STRUCTURE,), (0, 1))
    np.testing.assert_array_equal(f.struct[1], f.struct[4])       # sensors 1 and 5
    g = free.fit((dg.STRUCTURE,), (0, 1))
    assert f.cost >= g.cost * (1 - 1e-9)                          # a subfamily


def test_a_differential_gain_is_not_absorbed_by_the_tied_term(models):
    """A gain on sensor 1 and not on its mirror sensor 5 (a manufacturing difference): the
    untied term takes most of it (test_refit's pinned 0.797, scale held), the tied term
    only what is common to the pair."""
    base, data, free, tied = models
    train = (0, 1, 2)

    def absorbed(model, pert):
        res = [dg.at_data(pert, data, k) for k in train]
        r0 = np.concatenate(res)
        r1 = np.concatenate(model._project((dg.STRUCTURE,), np.ones(1), train, res,
                                           base.d)[0])
        return 1.0 - (r1 @ r1) / (r0 @ r0)
    one = base.d * (np.arange(len(CHANNELS)) == 1)[None, :]
    diff = base.d * ((np.arange(len(CHANNELS)) == 1).astype(float)
                     - (np.arange(len(CHANNELS)) == 4))[None, :]
    assert absorbed(free, one) == pytest.approx(0.797, rel=0.01)
    assert absorbed(tied, diff) < 0.01
    # one = (common + differential) / 2, the halves orthogonal (d_1 = d_5): the tied term
    # takes the common half as the free term does, and nothing of the other
    common = base.d * ((np.arange(len(CHANNELS)) == 1) | (np.arange(len(CHANNELS)) == 4))
    assert absorbed(tied, common) == pytest.approx(absorbed(free, common), rel=0.02)
    assert absorbed(tied, one) == pytest.approx(0.5 * absorbed(tied, common), rel=0.02)
