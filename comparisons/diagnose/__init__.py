"""``foamsim diagnose``: where the sim-to-real gap lies, which catalogued effect explains it,
and how far it shrinks on withheld trials.

Steps (docs/diagnosis.md states every definition):
1. simulate the protocol once; normalise the logs (``logs.normalise``); the paper's scale
   (one global % of R0 per simulator unit) is fitted by least squares over all trials and
   channels on t <= the first event's window end (Fig. 4b: the data before the first event
   and the first event's response);
2. localisation: residual RMS (real - scaled simulation) per channel and window, and the
   paper's event metric for real and scaled simulated data;
3. attribution by leave-one-trial-out forward selection over the catalogue
   (``effects.py``); every model refits its own global scale (a nuisance parameter) on the
   training trials; the acceptance rules are the constants below, fixed before any test
   or benchmark was run;
4. Shapley shares of the held-out error reduction among the accepted effects.

Acceptance rules (all must hold for the candidate added to the current set S):
- ``improves every fold``: held-out MSE(S + e) < MSE(S) in every fold;
- ``closes the gap``: mean reduction >= MIN_GAP_FRACTION x the noise-corrected gap of S,
  gap(S) = mean held-out MSE(S) - noise_floor**2, and gap(S) > 0;
- ``above the noise``: mean reduction >= MIN_NOISE_FRACTION x noise_floor**2 and
  >= MIN_REDUCTION_ABS;
- ``transfers``: the effect's signed amplitude (drift rate) has one sign in every fold;
- ``significant``: the fold-pooled reduction is significant against a seeded block
  bootstrap of the trials' noise (``null_noise``, ``significance``), z >= the normal
  quantile of BOOT_FAMILY_ALPHA / (candidates tested in the step).
The candidate passing them with the largest mean reduction is added; selection stops when
none passes. Nothing accepted -> ``selected_effects = []`` (reported as ``none``).

noise_floor: the trial-to-trial RMS, sqrt(sum (y_k - mean_k y)**2 / ((n - 1) N)) over the
trials resampled on the simulation grid (t >= 5 s): the error no deterministic model of the
protocol can beat on a withheld trial.

Modules: ``data`` (the logs on the simulation grid, the windows), ``noise`` (noise floor,
bootstrap, significance), ``model`` (the simulated base and the fitted model), ``rules``
(the acceptance rules as one record, ``SELECTION_RULES``), ``selection`` (the forward
selection, Shapley shares), ``localisation`` (scale, residual windows, structural
remainder), ``identifiability`` (the classes the accepted model cannot tell apart, the
protocol that would separate each), ``records`` (diagnosis.json's parts), ``pipeline``
(``diagnose``).
"""
from ..logs import normalise
from ..windows import RAMP_WINDOW_S, VALIDATION7_WINDOWS, windows_for
from .data import Data, _at_grid, at_data, build_data
from .localisation import localisation, paper_scale
from .model import (ORDER, STRUCT_DEGREE, STRUCTURE, Fit, Model, Setup, level_basis,
                    mirror_groups, simulate_base)
from .noise import NullNoise, noise_floor, null_noise, significance
from .pipeline import diagnose, prepare
from .records import Diagnosis, DiagnosisRecord, _finite
from .rules import (BLOCK_CORR_TIMES, BOOT_FAMILY_ALPHA, BOOT_REPLICATES, BOOT_SEED,
                    FOLD_VARIANCE_FACTOR, MAX_BLOCK_FRACTION, MAX_SHAPLEY_EFFECTS,
                    MIN_BLOCK_SAMPLES, MIN_GAP_FRACTION, MIN_NOISE_FRACTION, MIN_PRIOR_NOISE,
                    MIN_REDUCTION_ABS, RULES, SCORE_FROM_S, SELECTION_RULES, STRUCT_MIN_PCT,
                    STRUCT_MSE_FACTOR, SelectionRules)
from .selection import PARAM_GROUP, Selection, forward_selection, shapley

__all__ = [
    "BLOCK_CORR_TIMES", "BOOT_FAMILY_ALPHA", "BOOT_REPLICATES", "BOOT_SEED", "Data",
    "Diagnosis", "DiagnosisRecord", "FOLD_VARIANCE_FACTOR", "Fit", "MAX_BLOCK_FRACTION", "MAX_SHAPLEY_EFFECTS",
    "MIN_BLOCK_SAMPLES", "MIN_GAP_FRACTION", "MIN_NOISE_FRACTION", "MIN_PRIOR_NOISE",
    "MIN_REDUCTION_ABS", "Model", "NullNoise", "ORDER", "PARAM_GROUP", "RAMP_WINDOW_S",
    "RULES", "SCORE_FROM_S", "SELECTION_RULES", "STRUCTURE", "STRUCT_DEGREE",
    "STRUCT_MIN_PCT", "STRUCT_MSE_FACTOR", "Selection", "SelectionRules", "Setup",
    "VALIDATION7_WINDOWS", "_at_grid", "_finite", "at_data", "build_data", "diagnose",
    "forward_selection", "level_basis", "localisation", "mirror_groups", "noise_floor", "normalise",
    "null_noise", "paper_scale", "prepare", "shapley", "significance", "simulate_base",
    "windows_for"]
