"""The acceptance rules of the forward selection, as one record.

Every constant was fixed in code before the test or benchmark it governs was run
(docs/diagnosis.md gives the history of each). ``SELECTION_RULES`` is the record the
selection reads; the module-level names are the same values under their public names."""
from __future__ import annotations

from dataclasses import dataclass

from ..logs import R0_SECONDS

RULES = ("improves_every_fold", "closes_gap", "above_noise", "transfers", "significant")


@dataclass(frozen=True)
class SelectionRules:
    """A candidate e is added to the set S when all of ``names`` hold (docs/diagnosis.md):
    held-out MSE(S + e) < MSE(S) in every fold; mean reduction >= min_gap_fraction x
    gap(S) > 0; >= min_noise_fraction x noise_floor**2 and >= min_reduction_abs; one sign
    of the signed amplitude in every fold; z >= the normal quantile of family_alpha /
    (candidates tested in the step) against the block bootstrap of the noise."""
    names: tuple = RULES
    min_gap_fraction: float = 0.25       # closes >= 25 % of the current noise-corrected gap
    min_noise_fraction: float = 0.05     # reduction >= 5 % of the noise variance
    min_reduction_abs: float = 1e-4      # [(% of R0)^2] and >= (0.01 % of R0)^2
    score_from_s: float = R0_SECONDS     # held-out errors over samples with t >= 5 s
    # significance against coloured noise (block bootstrap, ``noise.null_noise``)
    boot_replicates: int = 499           # replicates of each held-out trial's noise
    fold_variance_factor: float = 2.0    # fold-pooled null variance of the cross term
    family_alpha: float = 0.01           # per selection step, Bonferroni over candidates
    block_corr_times: float = 10.0       # block = 10 x the noise's 1/e correlation time ...
    min_block_samples: int = 10          # ... but >= 10 samples
    max_block_fraction: float = 0.25     # ... and <= 1/4 of the trial's duration
    boot_seed: int = 20240606            # the bootstrap's seed (the diagnosis is deterministic)
    # precedence among the passing candidates of a step
    parameters_first: bool = True        # a passing parameter is added before anything else
    structure_lookahead: bool = True     # the term only if it passes once the best effect is in
    # the structural remainder: a cell (sensor class x window) is one when its residual MSE
    # >= struct_mse_factor x noise_floor**2 and sqrt(MSE - noise_floor**2) >= struct_min_pct
    struct_mse_factor: float = 3.0
    struct_min_pct: float = 0.5          # [% of R0]
    max_shapley_effects: int = 4         # Shapley over more accepted players is not computed

    def record(self, corr_time_s: float, block_s: float, structural: dict) -> dict:
        """The ``rules`` entry of diagnosis.json."""
        return {"min_gap_fraction": self.min_gap_fraction,
                "min_noise_fraction": self.min_noise_fraction,
                "min_reduction_abs_pct2": self.min_reduction_abs,
                "score_from_s": self.score_from_s,
                "folds": "leave one trial out",
                "significance": {"replicates": self.boot_replicates,
                                 "family_alpha_per_step": self.family_alpha,
                                 "fold_variance_factor": self.fold_variance_factor,
                                 "block_corr_times": self.block_corr_times,
                                 "min_block_samples": self.min_block_samples,
                                 "max_block_fraction": self.max_block_fraction,
                                 "seed": self.boot_seed,
                                 "corr_time_s": corr_time_s,
                                 "block_s": block_s},
                "structural": structural}


SELECTION_RULES = SelectionRules()

MIN_GAP_FRACTION = SELECTION_RULES.min_gap_fraction
MIN_NOISE_FRACTION = SELECTION_RULES.min_noise_fraction
MIN_REDUCTION_ABS = SELECTION_RULES.min_reduction_abs
MAX_SHAPLEY_EFFECTS = SELECTION_RULES.max_shapley_effects
SCORE_FROM_S = SELECTION_RULES.score_from_s
BOOT_REPLICATES = SELECTION_RULES.boot_replicates
FOLD_VARIANCE_FACTOR = SELECTION_RULES.fold_variance_factor
BOOT_FAMILY_ALPHA = SELECTION_RULES.family_alpha
BLOCK_CORR_TIMES = SELECTION_RULES.block_corr_times
MIN_BLOCK_SAMPLES = SELECTION_RULES.min_block_samples
MAX_BLOCK_FRACTION = SELECTION_RULES.max_block_fraction
BOOT_SEED = SELECTION_RULES.boot_seed
STRUCT_MSE_FACTOR = SELECTION_RULES.struct_mse_factor
STRUCT_MIN_PCT = SELECTION_RULES.struct_min_pct
MIN_PRIOR_NOISE = 0.05       # [% of R0] noise used for the gain prior when the floor is ~0
