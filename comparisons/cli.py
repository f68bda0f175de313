"""``foamsim diagnose`` and ``foamsim surrogate``.

Wiring (in foamsim_cli.py, by its owner)::

    from comparisons.cli import add_parsers
    add_parsers(sub)        # adds "diagnose" and "surrogate", each with func=run -> int

Exit status: 0 on success; 2 with one line ``foamsim <cmd>: error: ...`` on bad input
(InputError); nothing is written then.
"""
from __future__ import annotations

import sys


def add_parsers(subparsers):
    p = subparsers.add_parser(
        "diagnose", help="diagnose the sim-to-real gap in sensor logs",
        description="Localise the gap between measured sensor logs and the simulated "
                    "protocol, attribute it to catalogued effects by leave-one-trial-out "
                    "forward selection, and write diagnosis.json and PNGs into --out.")
    p.add_argument("--data", required=True, metavar="FILE",
                   help="CSV trial,time_s,module,sensor,resistance (>= 2 trials)")
    p.add_argument("--protocol", default="validation7", help="validation7 | protocol TOML")
    p.add_argument("--params", default=None, metavar="FILE", help="parameter TOML")
    p.add_argument("--effects", default="all",
                   help="candidate effects: all (default) or a comma-separated subset")
    p.add_argument("--no-png", action="store_true", help="skip the PNGs")
    p.add_argument("--out", required=True, metavar="DIR", help="output directory")
    p.set_defaults(func=run, command="diagnose")

    p = subparsers.add_parser(
        "surrogate", help="SYNTHETIC hardware-like sensor logs (simulator + effects + noise)",
        description="Write a synthetic data set in the measured-log CSV format: the "
                    "simulator plus chosen effects (seeded-random or --set parameters), "
                    "per-sensor R0 offsets, white and AR(1) noise; sensor 4 left out.")
    p.add_argument("--protocol", default="validation7", help="validation7 | protocol TOML")
    p.add_argument("--params", default=None, metavar="FILE", help="parameter TOML")
    p.add_argument("--effects", default="none",
                   help="none | comma-separated: drift,leak,transient,relaxation,"
                        "hysteresis,gain")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--trials", type=int, default=3)
    p.add_argument("--noise", type=float, default=0.5, help="white noise sd [%% of R0]")
    p.add_argument("--ar-noise", type=float, default=0.0,
                   help="AR(1) noise stationary sd [%% of R0]")
    p.add_argument("--ar-rho", type=float, default=0.9, help="AR(1) coefficient in [0, 1)")
    p.add_argument("--scale-factor", type=float, default=1.0,
                   help="x the paper's processing scale (100 / simulated output at rest)")
    p.add_argument("--drift-form", default="exponential", choices=["exponential", "linear"])
    p.add_argument("--leak-exponent", type=float, default=1.0,
                   help="leak ds/dt = -lambda s**exponent")
    p.add_argument("--set", action="append", default=[], metavar="EFFECT.PARAM=VALUE",
                   help="fix a true parameter, e.g. leak.lambda_per_s=0.01 (repeatable)")
    p.add_argument("--effect-trials", default=None, metavar="K[,K...]",
                   help="only these trials get the effects (the others the bare simulator)")
    p.add_argument("--truth", default=None, metavar="FILE",
                   help="also write the truth as JSON here")
    p.add_argument("--out", required=True, metavar="FILE", help="output CSV")
    p.set_defaults(func=run, command="surrogate")


def _diagnose(a) -> int:
    from spring_model.io import staged_dir, to_json
    from spring_model.params import load_params
    from spring_model.protocol import check_protocol, load_protocol
    from spring_model.errors import InputError
    from . import effects as fx
    from .diagnose import diagnose
    from .logs import read_logs
    params = load_params(a.params)
    protocol = load_protocol(a.protocol)
    layout = check_protocol(protocol)
    if a.effects == "all":
        cands = fx.NAMES
    else:
        cands = tuple(n.strip() for n in a.effects.split(","))
        bad = [n for n in cands if n not in fx.NAMES]
        if bad or not cands:
            raise InputError(f"--effects {a.effects!r}: expected 'all' or a comma-separated "
                             f"subset of {', '.join(fx.NAMES)}")
    logs = read_logs(a.data, layout.n_modules)
    rec = diagnose(logs, protocol, params, candidates=cands)
    with staged_dir(a.out) as tmp:
        if not a.no_png:
            from .plots import plot_channels, plot_localisation
            plot_channels(tmp / "diagnosis_channels.png", rec)
            plot_localisation(tmp / "localisation.png", rec)
        rec.pop("_plot")
        (tmp / "diagnosis.json").write_text(to_json(rec))
    h = rec["heldout"]
    print(f"diagnose: {len(rec['trials'])} trials, {len(rec['channels'])} channels, noise "
          f"floor {rec['noise_floor']['rms_pct_of_R0']:.3g} % of R0; selected: "
          f"{rec['verdict']}; held-out RMS {h['base_rms']:.3g} -> {h['final_rms']:.3g} % of R0; "
          f"{rec['seconds']:.1f} s -> {a.out}/diagnosis.json")
    return 0


def _trial_list(text):
    from spring_model.errors import InputError
    if text is None:
        return None
    try:
        return tuple(int(x) for x in text.split(","))
    except ValueError:
        raise InputError(f"--effect-trials {text!r}: expected comma-separated trial ids") from None


def _surrogate(a) -> int:
    from spring_model.io import atomic_write_text, to_json
    from spring_model.params import load_params
    from spring_model.protocol import load_protocol
    from .surrogate import SurrogateSpec, make_surrogate, parse_effects, parse_overrides
    params = load_params(a.params)
    protocol = load_protocol(a.protocol)
    spec = SurrogateSpec(effects=parse_effects(a.effects), trials=a.trials, seed=a.seed,
                         noise=a.noise, ar_noise=a.ar_noise, ar_rho=a.ar_rho,
                         scale_factor=a.scale_factor, drift_form=a.drift_form,
                         leak_exponent=a.leak_exponent, overrides=parse_overrides(a.set),
                         effect_trials=_trial_list(a.effect_trials))
    text, rec = make_surrogate(protocol, params, spec)
    if a.truth:
        atomic_write_text(a.truth, to_json(rec))
    atomic_write_text(a.out, text)
    print(f"surrogate (synthetic): {a.trials} trials, effects "
          f"{','.join(rec['effects']) or 'none'}, seed {a.seed} -> {a.out}")
    return 0


def run(a) -> int:
    """Run ``foamsim diagnose`` or ``foamsim surrogate``; returns the exit status."""
    from spring_model.errors import InputError
    try:
        return _diagnose(a) if a.command == "diagnose" else _surrogate(a)
    except InputError as e:
        print(f"foamsim {a.command}: error: {' '.join(str(e).split())}", file=sys.stderr)
        return 2


def main(argv=None) -> int:
    """Stand-alone entry (until wired): ``python -m comparisons.cli diagnose ...``."""
    import argparse
    ap = argparse.ArgumentParser(prog="foamsim")
    sub = ap.add_subparsers(dest="cmd", required=True)
    add_parsers(sub)
    a = ap.parse_args(argv)
    return a.func(a)


if __name__ == "__main__":
    sys.exit(main())
