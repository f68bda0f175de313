"""Virtual load cell (paper Fig. 2e): the module gets stiffer as it inflates; the membrane
strip is near-linear to 1.85x."""
import numpy as np

from fem_reference.loadcell import loadcell_fem


def test_module_stiffness_rises_with_level_and_strip_is_linear():
    r = loadcell_fem([0.25, 0.5, 0.75], h=1.5, max_compression=3.0, n_steps=3)
    k = np.array(r["k_module"])
    print(f"k(s) = {k} N/mm, k_m = {r['k_membrane']:.3f} N/mm")
    assert np.all(np.diff(k) > 0), k
    assert np.all(k > 0)
    # force against compression is near-linear at every level (Fig. 2e)
    d = np.concatenate([[0], r["compression"]])
    for F in r["force"]:
        F = np.concatenate([[0], F])
        fit = np.polyval(np.polyfit(d, F, 1), d)
        assert np.abs(F - fit).max() < 0.1 * F.max()
    el, fs = np.array(r["strip"]["elongation"]), np.array(r["strip"]["force"])
    assert np.abs(fs - np.polyval(np.polyfit(el, fs, 1), el)).max() < 0.03 * fs.max()
    assert 0.2 < r["k_membrane"] < 5
