"""The Bode figure (PNG) and its data (CSV).

``bode.png``: the perceived impedance |Z| (the paper's figure: magnitude
over frequency per mode, measured as continuous lines, the analytic model
dashed), its phase, and the tool-over-handle magnitude |T_x|, with each
mode's resonance marked. ``bode.csv``: one row per frequency bin of the
estimate; per mode the measured |Z| (N m/rad), phase (deg), coherence,
|T_x|, and for H and L the model's |Z| and |T_x| at the same frequency.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .experiment import SysidResult

COLORS = {"H": "tab:red", "L": "tab:blue", "A": "tab:green"}
NAMES = {"H": "H (k 100, b 0.8)", "L": "L (k 10, b 0.01)", "A": "A (adaptive)"}


def write_csv(results: list[SysidResult], path: str | Path) -> None:
    """Every mode's estimate on the estimate's frequency bins, in the sweep band."""
    ex = results[0].excitation
    f = results[0].impedance.f
    sel = (f >= ex.f0) & (f <= ex.f1)
    cols = [f[sel]]
    header = ["f_hz"]
    for r in results:
        if r.impedance.f.shape != f.shape or not np.allclose(r.impedance.f, f):
            raise ValueError("every mode must use the same frequency bins")
        z, tx = r.impedance, r.tool
        cols += [z.magnitude[sel], z.phase_deg(sel), z.coherence[sel], tx.magnitude[sel]]
        header += [f"{r.mode}_z_mag", f"{r.mode}_z_phase_deg", f"{r.mode}_z_coherence",
                   f"{r.mode}_tool_mag"]
        if r.model is not None:
            cols += [np.abs(r.model.impedance(f[sel])), np.abs(r.model.tool_over_handle(f[sel]))]
            header += [f"{r.mode}_z_mag_model", f"{r.mode}_tool_mag_model"]
    np.savetxt(path, np.column_stack(cols), delimiter=",", header=",".join(header), comments="",
               fmt="%.8g")


def write_png(results: list[SysidResult], path: str | Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_m, ax_p, ax_t) = plt.subplots(3, 1, figsize=(8.5, 10.5), sharex=True,
                                           gridspec_kw={"height_ratios": [3, 1.4, 2]})
    for r in results:
        ex = r.excitation
        c = COLORS.get(r.mode, "k")
        z, tx = r.impedance, r.tool
        sel = (z.f >= ex.f0) & (z.f <= ex.f1)
        label = f"{NAMES.get(r.mode, r.mode)}: measured, peak {r.resonance_hz:.2f} Hz"
        ax_m.loglog(z.f[sel], z.magnitude[sel], color=c, lw=1.4, label=label)
        phase_m = z.phase_deg(sel)
        ax_p.semilogx(z.f[sel], phase_m, color=c, lw=1.2)
        ax_t.loglog(tx.f[sel], tx.magnitude[sel], color=c, lw=1.4,
                    label=f"{r.mode}: measured, peak {r.tool_resonance_hz:.2f} Hz")
        fa, za, ta = r.analytic_f, r.analytic_impedance, r.analytic_tool
        if r.model is not None and fa is not None and za is not None and ta is not None:  # set together
            ax_m.loglog(fa, np.abs(za), color=c, ls="--", lw=1.2,
                        label=f"{r.mode}: analytic, peak {r.analytic_resonance_hz:.2f} Hz")
            phase = np.degrees(np.unwrap(np.angle(za)))
            # same branch as the measured phase at the first common frequency
            shift = 360.0 * np.round((np.interp(z.f[sel][0], fa, phase)
                                      - phase_m[0]) / 360.0)
            ax_p.semilogx(fa, phase - shift, color=c, ls="--", lw=1.0)
            ax_t.loglog(fa, np.abs(ta), color=c, ls="--", lw=1.2,
                        label=f"{r.mode}: analytic, peak {r.analytic_tool_resonance_hz:.2f} Hz")
        for ax in (ax_m, ax_t):
            ax.axvline(r.resonance_hz if ax is ax_m else r.tool_resonance_hz, color=c, lw=0.6,
                       alpha=0.5)
    ex = results[0].excitation
    ax_m.set_title("Perceived impedance Z = -handle torque / handle position")
    ax_m.set_ylabel("|Z| (N m/rad)")
    ax_p.set_ylabel("phase Z (deg)")
    ax_t.set_title("Tool motion over handle motion")
    ax_t.set_ylabel("|x_tool / x_handle|")
    ax_t.set_xlabel("frequency (Hz)")
    for ax in (ax_m, ax_p, ax_t):
        ax.grid(True, which="both", alpha=0.3)
        ax.set_xlim(ex.f0, ex.f1)
    ax_m.legend(fontsize=8, loc="upper left")
    ax_t.legend(fontsize=8, loc="lower left")
    amps = ", ".join(f"{r.mode} {r.excitation.amplitude:g} rad" for r in results)
    fig.suptitle(f"Closed-loop identification: handle chirp {ex.f0:g}-{ex.f1:g} Hz over "
                 f"{ex.sweep_time:g} s, amplitude {amps}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
