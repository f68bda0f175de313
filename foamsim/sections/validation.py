"""The validation sequence (paper Sec. IV-C, Fig. 4b): the section and the table rows of
the paper's statements (a)-(d) for every reading."""
from __future__ import annotations


def reading_rows(rec, label=None) -> list[str]:
    """Table rows of the paper's statements (a)-(d) (Sec. IV-C) for every compression reading
    of one validation record, at its weighting and A."""
    from studies.paper_check import PAPER_RATIO, RATIO_TOL
    w = rec.params.weighting
    rows = []
    for key, v in [(rec.params.compression, rec.variants.by_weighting[w])] + [
            (k, tab[w]) for k, tab in rec.variants.other_compressions.items()]:
        n = v.numbers
        a = v.facing_sensor_up_then_down
        b = v.average_up_during_inflation and v.average_down_after_deflation
        c = v.facing_sensor_rises and v.others_flat_or_fall
        r, wo = v.ratio_deflate_over_inflate, n.worst_other_over_facing
        d = r is not None and abs(r - PAPER_RATIO) <= RATIO_TOL * abs(PAPER_RATIO)
        yn = lambda x: "yes" if x else "no"
        tag = f"{label}: " if label else ""
        dflt = " (default)" if key == rec.params.compression and not label else ""
        rows.append(
            f"| {tag}{key}{dflt} | {n.facing_sensor_inflate_excess:+.3g} / "
            f"{n.facing_sensor_deflate_excess:+.3g} / {n.facing_sensor_end_minus_rest:+.3g}"
            f" | {yn(a)} | {v.inflate_excess:+.3g} / {v.deflate_excess:+.3g} | {yn(b)} | "
            f"{'-' if wo is None else f'{wo:.3f}'}"
            f" | {yn(c)} | {'-' if r is None else f'{r:+.3f}'} | {yn(d)} |")
    return rows


READINGS_HEADER = [
    "| reading | facing sensor: inflate / deflate excess / end - rest | (a) | average: "
    "inflate / deflate | (b) | worst other / facing | (c) | ratio | (d) |",
    "|---|---|---|---|---|---|---|---|---|"]


def validation_section(rec, figs, prefix="validation/", preset=None,
                       presets=()) -> list[str]:
    """``preset`` / ``presets``: (name, validation record, Fig. 4b file) of shipped parameter
    sets shown beside the defaults (the paper-check's ``paper``, the ``pneumatic`` model)."""
    from ..figures_validation import summary_lines
    c = rec.paper_ratio_comparison
    o = c.ours_default_variant
    lines = ["## Validation sequence (paper Sec. IV-C, Fig. 4b)", "",
             f"Protocol `{rec.protocol}`: 7 modules in the sleeve at level "
             f"{rec.initial_level:.4f} (3.5 s of inflation); module {rec.active_module} "
             "inflates to 1 from 34 s and deflates to 0 from 48 s; the centre module listens "
             f"(its sensor {rec.facing_sensor} faces the active module). Event metric: line "
             "fitted over the 2 s before the event, mean excess over it in (34, 48] s and "
             "(48, 62] s. Thresholds (fixed in code): average excess > 0 / < 0; facing sensor "
             "excess > 0; every other sensor's inflation excess < 10 % of the facing one's.", "",
             f"![Fig. 4b]({prefix}{figs[0]})", "", *summary_lines(rec), "",
             "Paper comparison, ratio deflate / inflate excess of the listener average:", "",
             "| | inflate | deflate | ratio |", "|---|---|---|---|",
             f"| ours ({o.weighting}/{o.compression}, A = {o.A}) | "
             f"{o.inflate_excess:+.3f} | {o.deflate_excess:+.3f} | {o.ratio:+.3f} |",
             f"| ours, processed as the hardware (% of R0) | "
             f"{o.inflate_excess_percent_of_R0:+.1f} % | "
             f"{o.deflate_excess_percent_of_R0:+.1f} % | "
             f"{o.deflate_excess_percent_of_R0 / o.inflate_excess_percent_of_R0:+.3f} |",
             f"| paper simulator | +12.7 | -33 | {c.paper_simulator.ratio:+.3f} |",
             f"| paper hardware | +18 % | -8 % | {c.paper_hardware.ratio:+.3f} |", "",
             f"All variants: ![variants]({prefix}{figs[1]})", "",
             f"A sweep (0 to 3): ![A sweep]({prefix}{figs[2]})", ""]
    if len(figs) > 3:
        lines += [f"The cluster with the active module inflated (cf. Fig. 1b): "
                  f"![cluster]({prefix}{figs[3]})", ""]
    lines += ["The paper's statements about its own simulator (Sec. IV-C; definitions in "
              "docs/experiments.md, study: `foamsim paper-check`) for every reading of Eq. (1), "
              f"{rec.params.weighting} weighting, A = {rec.params.A}: (a) facing "
              "sensor up after the inflation event, down after deflation, ending below rest; "
              "(b) listener average up, then down; (c) every other sensor's inflation excess "
              "< 10 % of the facing one's; (d) ratio = -2.6 +- 10 %.", "", *READINGS_HEADER,
              *reading_rows(rec)]
    shown = ([preset] if preset is not None else []) + list(presets)
    for name, prec, _ in shown:            # one table: the defaults' rows, then each preset's
        lines += reading_rows(prec, label=f"preset `{name}`")
    for name, _, pfig in shown:
        lines += ["", f"Fig. 4b with the preset `{name}` (`--params {name}`): "
                      f"![Fig. 4b, preset {name}]({prefix}{pfig})"]
    lines += [""]
    sw = rec.A_sweep
    for cname, tab in sw.tables.items():
        for w, d in tab.items():
            ok = [a for a, v in zip(sw.A, d.all_criteria) if v]
            lines.append(f"- {w} / {cname}: all four criteria true at A = "
                         f"{', '.join(f'{a:g}' for a in ok) if ok else 'none of 0..3'}")
    lines += ["", f"Data: `{prefix}validation.json`, `{prefix}listener_traces.csv`.", ""]
    return lines
