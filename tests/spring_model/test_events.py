"""The paper's event metric on synthetic signals with known answers."""
import numpy as np
import pytest

from spring_model.errors import InputError
from spring_model.events import event_excess

T = np.round(np.arange(0, 70.0001, 0.1), 10)


@pytest.mark.parametrize("slope", [0.0, 0.3, -1.7])
@pytest.mark.parametrize("h", [2.5, -0.8])
def test_step_on_a_line_gives_the_step_height(slope, h):
    y = 4.0 + slope * T + h * (T > 34.0)
    e = event_excess(T, y, 34.0, 48.0)
    assert e.excess == pytest.approx(h, abs=1e-10)
    assert e.slope == pytest.approx(slope, abs=1e-10)
    assert e.n_fit == 21 and e.n_window == 140


def test_ramp_after_the_event_gives_its_mean():
    # y rises linearly by 1/s for 4 s after the event, then holds: mean over (34, 48]
    tw = T[(T > 34) & (T <= 48)] - 34
    y = 1.0 + np.clip(T - 34.0, 0.0, 4.0)
    e = event_excess(T, y, 34.0, 48.0)
    assert e.excess == pytest.approx(np.clip(tw, 0, 4).mean(), abs=1e-12)


def test_vectorised_over_signals_and_line():
    y = np.column_stack([2 + 0.1 * T + 1.0 * (T > 48), -T + 3.0 * (T > 48)])
    e = event_excess(T, y, 48.0, 62.0)
    assert e.excess == pytest.approx([1.0, 3.0], abs=1e-10)
    assert e.line(np.array([48.0, 50.0]))[:, 1] == pytest.approx([-48.0, -50.0])


def test_noise_before_the_event_is_averaged_by_the_fit():
    rng = np.random.default_rng(1)
    y = 5 + 0.2 * T + 1.5 * (T > 34) + 0.01 * rng.standard_normal(len(T))
    assert event_excess(T, y, 34.0, 48.0).excess == pytest.approx(1.5, abs=0.02)


def test_bad_windows_are_refused():
    with pytest.raises(InputError, match="expected > event time"):
        event_excess(T, T, 34.0, 30.0)
    with pytest.raises(InputError, match="samples"):
        event_excess(T, T, 0.0, 5.0, fit_s=0.0)
    with pytest.raises(InputError, match="shape"):
        event_excess(T, T[:-1], 34.0, 48.0)
