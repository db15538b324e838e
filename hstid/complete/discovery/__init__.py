"""Model discovery: which physical effect is missing from the complete model.

:func:`~.workflow.discover` works on torque-stage runs split into *training* and *held-out*
runs, in this sequence:

1. **Nominal model.** Estimate the complete model on the training runs
   (:func:`hstid.complete.model.estimate_complete_model`), then re-estimate it on the fit
   signals (:func:`~.fits.nominal_on_fit_signals`); the re-estimate is the nominal model when
   it lowers their training V and does not predict the held-out runs worse.
2. **Localise** the disagreement (:func:`~.localise.locate_residuals`): per run and signal the
   free-run simulation error, its RMS by operating region (pressure level, motor speed, pump
   displacement, sign of d(i_p)/dt through dDp/dt, stumps = T_L peaks) and the residual tests
   of :func:`hstid.validation.residuals.resid` (autocorrelation, cross-correlation with D_p,
   D_m, T_L; 99 % bounds). These describe, they do not decide.
3. **Screen** every candidate of :data:`~.candidates.CANDIDATES` cheaply
   (:func:`~.screen.screen`): the squared correlation ρ² of the training residual with the
   candidate's *signature* (the change of the simulated signals when the effect is switched
   on at a few probe values), counted only when the signature points the right way. Screen,
   fits and refits use the *fit signals* (default p and ωm, not ωp:
   :data:`~.report.FIT_SIGNALS_REASON`).
4. **Fit alone** each screened candidate (:func:`~.fits.fit_effect_only`): its free parameters
   by least squares on the training runs, from the best probe, the rest of the model fixed.
   This ranks the candidates (relative fall of the training V) and gives each refit its start.
5. **Refit** the leaders (:class:`~.fits.Refitter`): the grey-box estimate on the training
   runs with the effect switched on and its parameters free (from the effect-only fit), the
   nominal free parameters and every effect accepted so far free as well. The *paired
   reference* is the current model re-estimated the same way (same criterion, same start, no
   new effect): a refit that only finds a better optimum of the nominal parameters is not
   credited to the effect.
6. **Test** (:func:`~.acceptance.acceptance_test`) on the *held-out* runs, with
   ``V = Σ_runs Σ_signals Σ_k (e/σ_s)²`` the normalised simulation-error sum of squares
   (σ_s the training scales) and V0 the smaller of the current model's and the paired
   reference's; all of these must hold:

   - likelihood-ratio F-test: ``F = ((V0 − V1)/q) / (V1/N_eff)`` exceeds the ``1 − alpha``
     quantile of F(q, N_eff) (alpha = 1 %), q the effect's free parameters and
     ``N_eff = Σ n / τ_int`` the effective number of samples (τ_int the integrated
     autocorrelation time of each residual series: free-run errors are strongly coloured, and
     using N would make any change "significant");
   - relative improvement ``(V0 − V1)/V0 ≥ min_improvement`` (5 %): the nominal model is
     imperfect, and a flexible effect can always soak up a little of what is really missing;
   - BIC on the estimation (training) data against the paired reference, with the same
     effective sample size: ``N_eff ln(V1/V0) + q ln N_eff < 0``;
   - and the held-out V of no fit signal rises significantly (an effect that buys a better
     pressure with a worse motor speed is compensating for something else).

   Each leader is tested twice, as its effect-only fit (the current model plus the effect) and
   as its refit, both against that V0 (the BIC against the model each is nested in); the one
   that passes with the lower held-out BIC over the fit signals stands for the candidate.
7. **Accept** among the candidates that pass the one with the lowest held-out BIC over the fit
   signals, and repeat with it in the model until nothing more passes.

Effects whose action lies inside a back-calculated torque equation
(:data:`~.candidates.NOT_IDENTIFIABLE`: Coulomb friction on the motor shaft, absorbed by the
probable TL of eq 6.5; on the pump shaft, absorbed by the probable Td of eq 6.3) are screened
and reported as ``identifiable: false`` with the reason (thesis §6.4.2), never refitted or
accepted.

The effects of ``[greybox.effects]`` are part of the nominal model: switched on from the start
at their configured values (estimated only where ``[greybox] free`` names one of their
parameters), never candidates.

:func:`~.workflow.discover` returns a :class:`~.report.DiscoveryReport`. Every score is a
free-run simulation from the measured state at sample 0 (see
:data:`hstid.complete.model.INITIAL_STATE_POLICY`). The discovery never reads the truth.
"""

from .acceptance import (
    ACCEPTANCE_CRITERION,
    AcceptanceTest,
    acceptance_test,
    effective_samples,
    held_out_bic,
    integrated_time,
    signature_score,
    significant_rise,
)
from .candidates import CANDIDATES, NOT_IDENTIFIABLE, REGRESSORS, Candidate, configured_effects
from .localise import SIGNAL_KEYS, describe_signature, locate_residuals
from .report import FIT_SIGNALS_REASON, CandidateRecord, DiscoveryOptions, DiscoveryReport
from .workflow import discover

__all__ = [
    "Candidate",
    "CANDIDATES",
    "NOT_IDENTIFIABLE",
    "REGRESSORS",
    "DiscoveryOptions",
    "FIT_SIGNALS_REASON",
    "ACCEPTANCE_CRITERION",
    "AcceptanceTest",
    "CandidateRecord",
    "DiscoveryReport",
    "SIGNAL_KEYS",
    "acceptance_test",
    "significant_rise",
    "held_out_bic",
    "effective_samples",
    "integrated_time",
    "signature_score",
    "locate_residuals",
    "describe_signature",
    "configured_effects",
    "discover",
]
