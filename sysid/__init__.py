"""System identification of the closed loop: the paper's Bode figure, measured and analytic.

The teleoperator is excited through the bus exactly as in a run: the
simulated operator drives the handle along a slow exponential chirp with a
stiff arm (a position source), the loop and the simulated Dyrac exchange
their frames on the in-process CAN bus in lockstep, and the trace gives:

* the **perceived impedance** Z(jw) = -tau_h / x_h in N m/rad: the torque
  the handle device applies against the hand (HANDLE_STATE.Torque) per
  radian of handle motion (HANDLE_STATE.Pos). Torque over position rather
  than over velocity because the paper compares stiffness settings: at low
  frequency |Z| is the tool's inertia (m w^2), at the tool's resonance it
  peaks, above it the tool's spring and the PD coupling C_m take over;
* the **tool motion over handle motion** T_x(jw) = x_tool / x_h.

Both are H1 estimates (Welch cross-spectra, :mod:`dyrac.sysid.estimate`). For the
fixed modes H and L the linear closed-loop model (:mod:`dyrac.sysid.model`) gives
the analytic curves, drawn dashed as in the paper's figure.

``resonance_hz`` of a mode is the frequency of the most prominent local
maximum of the measured |Z| inside the sweep band (refined between bins);
``analytic_resonance_hz`` is the same on the model's |Z|. For L it sits on
sqrt(k/m)/(2 pi) = 4.50 Hz; for H (damping ratio 0.36) the impedance peak
lies above the undamped 14.2 Hz, at 15.2 Hz, in the model as in the
measurement.

Mode A is not linear: its stiffness follows the handle speed, so its
resonance depends on the excitation amplitude (a larger motion is faster,
hence softer, hence resonates lower): about 13.9 Hz at 0.02 rad, 9.8 Hz at
0.05 rad (the default, 7.3 N m peak torque), 7.9 Hz at 0.1 rad,
and the paper's 6.5 Hz near 0.25 rad; from 0.1 rad on the resonant torque
exceeds the handle's 10 N m limit (see :func:`dyrac.sysid.experiment.amplitude_study`).

Modules: :mod:`dyrac.sysid.experiment` (the runs), :mod:`dyrac.sysid.estimate`,
:mod:`dyrac.sysid.model`, :mod:`dyrac.sysid.plot` (``bode.png``, ``bode.csv``).
"""

from __future__ import annotations

from .experiment import DEFAULT_AMPLITUDE, Excitation, SysidError, SysidResult, identify

__all__ = ["DEFAULT_AMPLITUDE", "Excitation", "SysidError", "SysidResult", "identify"]
