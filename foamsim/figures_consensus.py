"""Figures, renders and the markdown table of the consensus experiment (Fig. 5b/5c, the
alpha sweep, robustness): application code, fed by ``spring_model.consensus`` records."""
from __future__ import annotations

import numpy as np

from spring_model.consensus import BLOCK, LAWS, STOP_FRACTION
from studies.consensus import ConsensusExperiment, ConsensusRecord

from .figures import _plt


def plot_fig5b(path, exp: ConsensusExperiment):
    plt = _plt()
    runs, net = exp.runs, exp.network
    rows = net.layout.rows
    cmap = plt.get_cmap("viridis")
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5), dpi=120, sharey=True)
    for ax, law in zip(axes, LAWS):
        r = runs[law]
        it = np.arange(len(r.strain))
        for i in range(net.n_modules):
            ax.plot(it, r.strain[:, i], color=cmap(rows[i] / max(rows.max(), 1)), lw=0.5)
        ax.set_title(f"{law} (Eq. {2 if law == 'communication' else 3}), "
                     f"{r.iterations} iterations", fontsize=10)
        ax.set_xlabel("iteration")
        if law == "proprioceptive":
            ax.axhline(r.eps_star, color="r", ls=":", lw=1, label=f"eps* = {r.eps_star:.3f}")
            ax.legend(fontsize=8)
    axes[0].set_ylabel("module strain eps_i [sensor units]")
    sm = plt.cm.ScalarMappable(cmap=cmap, norm=plt.Normalize(0, rows.max()))
    fig.colorbar(sm, ax=axes, label="row")
    fig.savefig(path)
    plt.close(fig)


def plot_fig5c(path, exp: ConsensusExperiment):
    rec = exp.record
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(12, 4), dpi=120)
    for law, c in zip(LAWS, ("C0", "C1")):
        bc = rec.laws[law].block_change
        axes[0].plot(bc.iteration, bc.mean_change, c, marker=".", ms=3, lw=1, label=law)
        axes[1].semilogy(bc.iteration, bc.mean_abs_change, c, lw=1, label=law)
    axes[0].axhline(0, color="k", lw=0.5)
    axes[0].set_ylabel(f"mean change of eps over {BLOCK} iterations")
    axes[1].set_ylabel(f"mean |change of eps_i| over {BLOCK} iterations")
    for ax in axes:
        ax.set_xlabel("iteration")
        ax.set_xscale("symlog", linthresh=50)
        ax.legend(fontsize=8)
    fig.suptitle("Fig. 5c: change in average strain every 4 iterations", fontsize=10)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def plot_convergence(path, exp: ConsensusExperiment):
    rec = exp.record
    plt = _plt()
    fig, axes = plt.subplots(1, 2, figsize=(12, 4), dpi=120)
    for law, c in zip(LAWS, ("C0", "C1")):
        h = rec.laws[law].history
        d = np.array(h.disagreement)
        axes[0].semilogy(d / d[0], c, label=law)
        axes[1].plot(h.bend_angle_deg, c, label=law)
    axes[0].axhline(STOP_FRACTION, color="k", ls=":", lw=1, label="stop (1 %)")
    axes[0].axhline(0.5, color="grey", ls=":", lw=1, label="half")
    axes[0].set_ylabel("disagreement / initial")
    axes[1].set_ylabel("bend angle [deg]")
    for ax in axes:
        ax.set_xlabel("iteration")
        ax.set_xscale("symlog", linthresh=50)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def plot_alpha_sweep(path, exp: ConsensusExperiment):
    rec = exp.record
    plt = _plt()
    sw = rec.alpha_sweep
    fig, axes = plt.subplots(2, 2, figsize=(12, 7.5), dpi=120)
    for i, law in enumerate(LAWS):
        d = sw.laws[law]
        a = np.array([r.alpha for r in d.runs])
        obs = np.array([np.nan if r.observed_local_rate is None else r.observed_local_rate
                        for r in d.runs])
        conv = np.array([r.converged_from_bent for r in d.runs])
        ag = np.linspace(0, a.max() * 1.05, 300)
        rho = [float(np.abs(1 - x * exp.spectra[law]).max()) for x in ag]
        ax = axes[0, i]
        ax.plot(ag, rho, "k-", lw=1, label="predicted spectral radius rho(T)")
        ax.plot(a, obs, "ro", ms=4, label="observed local growth per iteration")
        ax.axvline(d.alpha_crit_predicted, color="b", ls=":",
                   label=f"predicted alpha_crit = {d.alpha_crit_predicted:.4g}")
        oc = d.alpha_crit_observed
        if oc:
            ax.axvline(oc.alpha, color="r", ls=":", label=f"observed = {oc.alpha:.4g}")
        ax.axhline(1, color="grey", lw=0.5)
        ax.set_ylim(0.8, 1.5)
        ax.set_ylabel("growth factor per iteration")
        ax.set_title(law, fontsize=10)
        ax.legend(fontsize=7)
        ax = axes[1, i]
        its = np.array([r.iterations for r in d.runs])
        ax.semilogy(a[conv], its[conv], "go", label="reached 1 % from bent")
        ax.semilogy(a[~conv], its[~conv], "rx", label="did not (cap / diverged / solver)")
        ax.axvline(d.alpha_crit_predicted, color="b", ls=":")
        ax.set_xlabel("alpha [level / sensor unit]")
        ax.set_ylabel("iterations")
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def plot_robustness(path, exp: ConsensusExperiment):
    rec = exp.record
    plt = _plt()
    rb = rec.robustness
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2), dpi=120)
    for ax, law in zip(axes, LAWS):
        for k, r in enumerate(rb.laws[law].runs):
            d = exp.robustness_disagreement[law][k]
            ls = "-" if r.kind == "noise" else "--"
            ax.semilogy(d / d[0], ls, color=f"C{k}", lw=1,
                        label=f"{r.kind} {r.value}: bend {r.final_bend:+.2f} deg")
        clean = exp.runs[law].disagreement
        ax.semilogy(clean / clean[0], "k-", lw=2, label="clean")
        ax.axhline(STOP_FRACTION, color="k", ls=":", lw=1)
        ax.set_title(f"{law}: noise (sd per sensor) and stuck modules", fontsize=10)
        ax.set_xlabel("iteration")
        ax.set_ylabel("disagreement / initial")
        ax.legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def write_outputs(tmp, exp: ConsensusExperiment, *, render=True) -> list[str]:
    """consensus.json, the figures and (with ``render``) the pyvista renders, into ``tmp``."""
    rec = exp.record
    (tmp / "consensus.json").write_text(exp.to_json())
    runs = exp.runs
    np.savez_compressed(tmp / "consensus_history.npz", rows=exp.network.layout.rows,
                        **{f"{law}_{k}": getattr(runs[law], k) for law in LAWS
                           for k in ("strain", "levels", "disagreement", "bend_angle_deg",
                                     "mean_curvature")},
                        **{f"{law}_x_final": runs[law].x_final for law in LAWS},
                        x_initial=runs["communication"].x_initial)
    figs = ["fig5b_strain.png", "fig5c_block_change.png", "consensus_convergence.png"]
    plot_fig5b(tmp / figs[0], exp)
    plot_fig5c(tmp / figs[1], exp)
    plot_convergence(tmp / figs[2], exp)
    if rec.alpha_sweep is not None:
        plot_alpha_sweep(tmp / "alpha_sweep.png", exp)
        figs.append("alpha_sweep.png")
    if rec.robustness is not None:
        plot_robustness(tmp / "robustness.png", exp)
        figs.append("robustness.png")
    if render:
        from .render import render_sheet
        runs, net = exp.runs, exp.network
        allv = np.concatenate([runs[l].output_initial.ravel() for l in LAWS] +
                              [runs[l].output_final.ravel() for l in LAWS])
        clim = (float(allv.min()), float(allv.max()))
        r = runs["communication"]
        render_sheet(tmp / "render_initial.png", r.x_initial, net, r.output_initial,
                     title="initial: bent sheet (row i at level (i+1)/11)", clim=clim)
        figs.append("render_initial.png")
        for law in LAWS:
            r = runs[law]
            render_sheet(tmp / f"render_final_{law}.png", r.x_final, net, r.output_final,
                         title=f"final: {law}, {r.iterations} iterations", clim=clim)
            figs.append(f"render_final_{law}.png")
            render_sheet(tmp / f"render_final_{law}_own_scale.png", r.x_final, net,
                         r.output_final, title=f"final: {law} (own colour scale)")
            figs.append(f"render_final_{law}_own_scale.png")
    return figs


def summary_lines(rec: ConsensusRecord) -> list[str]:
    """The per-law table (markdown) of a consensus.json record."""
    lines = ["| law | iterations | seconds | disagreement initial -> final | bend [deg] "
             "initial -> final | iterations to half | straightens | non-monotonic change |",
             "|---|---|---|---|---|---|---|---|"]
    for law in LAWS:
        s = rec.laws[law]
        c = s.claims
        lines.append(
            f"| {law} | {s.iterations} | {s.seconds:.2f} | "
            f"{s.initial_disagreement:.3f} -> {s.final_disagreement:.4f} | "
            f"{s.initial_bend:+.2f} -> {s.final_bend:+.3f} | "
            f"{s.iterations_to_half_disagreement} | {c.straightens.value} "
            f"(bend ratio {c.straightens_bend.final_over_initial:.3g}) | "
            f"{c.change_in_average_strain_non_monotonic.value} |")
    return lines
