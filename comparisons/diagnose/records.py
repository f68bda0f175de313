"""diagnosis.json's parts: per-candidate comparisons, the held-out path, the gaps, and the
Diagnosis record that carries them with the arrays the figures need."""
from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, is_dataclass, replace

import numpy as np

from spring_model.records import to_json

from .. import effects as fx
from .. import refit as rf
from .data import Data
from .model import STRUCTURE, cv


# Non-finite floats: every float of a DiagnosisRecord (the dict parts included) that is NaN
# or infinite is None instead, set once in ``diagnose`` by ``_finite``; the record's
# non_finite_replaced lists their JSON paths. So typed fields read as diagnosis.json does.


def _finite(obj, path="", bad=None):
    """A copy of a record (dataclasses, dicts, lists) with every non-finite float replaced
    by None; ``bad`` collects the paths replaced."""
    if is_dataclass(obj) and not isinstance(obj, type):
        return replace(obj, **{f.name: _finite(getattr(obj, f.name), f"{path}/{f.name}", bad)
                               for f in fields(obj)})
    if isinstance(obj, dict):
        return {k: _finite(v, f"{path}/{k}", bad) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_finite(v, f"{path}/{i}", bad) for i, v in enumerate(obj)]
    if isinstance(obj, np.ndarray):
        return _finite(obj.tolist(), path, bad)
    if isinstance(obj, (float, np.floating)) and not math.isfinite(float(obj)):
        if bad is not None:
            bad.append(path)
        return None
    return obj


def _plain(obj):
    """A record as dicts and lists, keys in field order; a field marked ``omit_none`` is
    left out when None."""
    if is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: _plain(getattr(obj, f.name)) for f in fields(obj)
                if not (f.metadata.get("omit_none") and getattr(obj, f.name) is None)}
    if isinstance(obj, dict):
        return {k: _plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_plain(v) for v in obj]
    return obj


@dataclass(frozen=True)
class Compared:
    """The two sets compared: the selected set without and with the candidate."""
    before: list
    after: list


@dataclass(frozen=True)
class Comparison:
    """One candidate's leave-one-trial-out comparison (``compare``)."""
    accepted: bool
    compared: Compared
    heldout_rms_before: float
    heldout_rms_after: float
    heldout_rms_before_per_fold: list
    heldout_rms_after_per_fold: list
    gap_closed: float | None


@dataclass(frozen=True)
class EffectParam:
    """One parameter of an effect: the all-trials fit, the fold fits, their spread, bounds."""
    value: float
    folds: list
    spread: float
    bounds: list


@dataclass(frozen=True)
class EffectRecord(Comparison):
    shapley: float
    params: dict[str, EffectParam]
    selection_check: dict | None


@dataclass(frozen=True)
class ParameterRecord(Comparison):
    """A refittable mechanical parameter or A: the factor on the parameter file's value."""
    factor: float
    factor_folds: list
    factor_spread: float
    factor_bounds: list
    default: float
    value: float
    value_folds: list
    selection_check: dict | None


@dataclass(frozen=True)
class CompressionRecord(Comparison):
    default: str
    chosen: str
    value_if_refitted: str
    folds: list
    choices: list
    selection_check: dict | None


@dataclass(frozen=True)
class RefittedParameters:
    candidates: list
    selected: list
    summary: str
    parameters: dict[str, ParameterRecord]
    compression: CompressionRecord | None
    shapley_group: float
    linearisation_check: dict
    sensitivity_seconds: float
    method: str


@dataclass(frozen=True)
class ParametersGap:
    selected: list
    heldout_rms_without: float
    heldout_rms_with: float
    where: dict | None
    shapley: float


@dataclass(frozen=True)
class EffectsGap:
    selected: list
    heldout_rms_without: float
    heldout_rms_with: float
    where: dict | None


@dataclass(frozen=True)
class StructuralGap:
    finding: str
    present: bool
    term_accepted: bool
    heldout_rms_without: float | None
    heldout_rms_final: float
    where: dict | None
    shapley: float
    noise_floor: float


@dataclass(frozen=True)
class Gaps:
    """Each group's share of the gap: parameters, effects, the structural term."""
    parameters: ParametersGap
    effects: EffectsGap
    structural: StructuralGap
    base_mismatch: dict
    note: str


@dataclass(frozen=True)
class NoiseFloor:
    rms_pct_of_R0: float
    method: str


@dataclass(frozen=True, kw_only=True)
class PathStep:
    """One step of the held-out path; ``added`` is absent from the first (the bare
    simulator)."""
    effects: list
    parameters: list
    structure: bool
    added: str | None = field(default=None, metadata={"omit_none": True})
    heldout_rms: float


@dataclass(frozen=True)
class Heldout:
    base_rms: float
    final_rms: float
    base_rms_per_fold: list
    final_rms_per_fold: list
    shrinkage: list
    path: list[PathStep]
    shrinkage_note: str


@dataclass(frozen=True)
class FinalFit:
    scale_pct_per_sim_unit: float
    params: dict[str, list]
    parameter_factors: dict[str, float]
    compression: str


@dataclass(frozen=True)
class DiagnosisRecord:
    """The content of diagnosis.json, its keys in order. identifiability, structural,
    localisation, forward_selection and rules are the records of their modules, as dicts."""
    selected_effects: list
    verdict: str
    verdict_parameters: str
    not_separable: list
    not_separable_absorbed: list
    identifiability: dict
    refitted_parameters: RefittedParameters
    structural: dict
    gaps: Gaps
    effects: dict[str, EffectRecord]
    localisation: dict
    noise_floor: NoiseFloor
    heldout: Heldout
    shapley_unit: str
    forward_selection: list
    final_fit: FinalFit
    rules: dict
    protocol: str
    trials: list
    channels: list
    samples_outside_protocol: int
    seconds: float
    non_finite_replaced: list = ()

    def to_dict(self) -> dict:
        return _plain(self)


@dataclass(frozen=True)
class Diagnosis:
    """A diagnosis: ``record`` is the content of diagnosis.json; beside it the arrays the
    figures need: base (the simulated protocol), data (the normalised logs), scale [% of R0
    per simulator unit] and final (T, C) the simulation with the accepted effects."""
    record: DiagnosisRecord
    base: object
    data: Data
    scale: float
    final: np.ndarray

    def to_json(self) -> str:
        return to_json(self.record.to_dict())


def compare(st, e, selected, final):
    """The selected set without/with candidate e, leave one trial out: (record, the fold
    fits with e, the all-trials fit with e)."""
    model, folds, s2 = st.model, st.folds, st.sigma ** 2
    if e in selected:
        before_set = tuple(x for x in selected if x != e)
        after_set = tuple(selected)
    else:
        before_set, after_set = tuple(selected), tuple(selected) + (e,)
    _, mb = cv(model, before_set, folds)
    fa, ma = cv(model, after_set, folds)
    gap = float(mb.mean() - s2)
    red = float(mb.mean() - ma.mean())
    # a rejected candidate's all-trials fit (record only) starts from the final fit, the
    # way the selection's fold fits start from the fits they extend
    full = model.fit(after_set, st.all_trials, None if e in selected else final)
    return Comparison(accepted=e in selected,
                      compared=Compared(before=list(before_set), after=list(after_set)),
                      heldout_rms_before=float(np.sqrt(mb.mean())),
                      heldout_rms_after=float(np.sqrt(ma.mean())),
                      heldout_rms_before_per_fold=np.sqrt(mb).tolist(),
                      heldout_rms_after_per_fold=np.sqrt(ma).tolist(),
                      gap_closed=(red / gap) if gap > 0 else None), fa, full


def _fields(c: Comparison) -> dict:
    """A comparison's fields, to extend into a record."""
    return {f.name: getattr(c, f.name) for f in fields(Comparison)}


def effect_records(st, candidates, selected, final, checks,
                   shap) -> dict[str, EffectRecord]:
    out = {}
    for e in candidates:
        eff = st.model.cat[e]
        r, fa, full = compare(st, e, selected, final)
        prm = {}
        for i, nm in enumerate(eff.names):
            fv = [float(f.params[e][i]) for f in fa]
            prm[nm] = EffectParam(value=float(full.params[e][i]), folds=fv,
                                  spread=float(np.max(fv) - np.min(fv)),
                                  bounds=[eff.lower[i], eff.upper[i]])
        out[e] = EffectRecord(**_fields(r),
                              shapley=float(shap.get(e, 0.0)) if e in selected else 0.0,
                              params=prm, selection_check=checks.get(e))
    return out


def parameter_records(st, params, selected, final, checks) -> tuple:
    """({name: ParameterRecord} per mechanical parameter and A, CompressionRecord or None)."""
    par_rec, comp_rec = {}, None
    sens = st.sens
    for n in st.pnames:
        r, fa, full = compare(st, n, selected, final)
        if n == "compression":
            comp_rec = CompressionRecord(
                **_fields(r), default=sens.mode0,
                chosen=(final.mode if n in selected else sens.mode0),
                value_if_refitted=full.mode, folds=[f.mode for f in fa],
                choices=[m for m in rf.COMPRESSIONS if m != sens.mode0],
                selection_check=checks.get(n))
            continue
        fv = [math.exp(float(f.params[n][0])) for f in fa]
        v0 = float(rf.param_value(params, n))
        fac = math.exp(float(full.params[n][0]))
        par_rec[n] = ParameterRecord(
            **_fields(r), factor=fac, factor_folds=fv,
            factor_spread=float(np.max(fv) - np.min(fv)),
            factor_bounds=list(rf.FACTOR_BOUNDS), default=v0, value=v0 * fac,
            value_folds=[v0 * f for f in fv], selection_check=checks.get(n))
    return par_rec, comp_rec


def heldout_path(st, selected, base_mse) -> list[PathStep]:
    """Held-out RMS after each selection step, from the bare simulator."""
    path, acc = [PathStep(effects=[], parameters=[], structure=False,
                          heldout_rms=float(np.sqrt(base_mse.mean())))], ()
    for e in selected:
        acc = acc + (e,)
        path.append(PathStep(
            effects=[x for x in acc if x in fx.NAMES],
            parameters=[x for x in acc if x in rf.REFIT_PARAMS],
            structure=STRUCTURE in acc, added=e,
            heldout_rms=float(np.sqrt(cv(st.model, acc, st.folds)[1].mean()))))
    return path


def name_of(n, final) -> str:
    """A selected name in words."""
    if n == STRUCTURE:
        return "the quasi-static structural term"
    if n == "compression":
        return f"compression {final.mode}"
    if n in rf.REFIT_PARAMS:
        return f"{n} x{math.exp(float(final.params[n][0])):.3g}"
    return n
