"""The options and the report of discovery: :class:`DiscoveryOptions` in,
:class:`DiscoveryReport` (with one :class:`CandidateRecord` per candidate and round) out."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..._json import jsonable
from .acceptance import ACCEPTANCE_CRITERION, AcceptanceTest
from .candidates import REGRESSORS
from .localise import SIGNAL_KEYS

__all__ = ["DiscoveryOptions", "FIT_SIGNALS_REASON", "CandidateRecord", "DiscoveryReport"]


@dataclass(frozen=True)
class DiscoveryOptions:
    """Thresholds of the loop.

    Attributes
    ----------
    alpha : float
        Level of the held-out F-test [1].
    min_improvement : float
        Least relative held-out improvement of V to accept [1].
    n_leaders : int
        Candidates refitted per round (best effect-only gains).
    max_effects : int
        Most effects accepted.
    max_nfev : int or None
        Optimiser evaluations per refit (default: config ``[greybox] max_evaluations``).
    max_tau : int
        Largest lag [samples] summed in the integrated autocorrelation time.
    candidates : tuple of str or None
        Restrict the vocabulary (default all of :data:`~.candidates.CANDIDATES`).
    signals : tuple of str
        Signals (``p``, ``n_p``, ``n_m``) in the acceptance criterion V (default the pressure:
        the speeds of held-out runs in the other gear carry the nominal model's own gear
        mismatch, which a flexible effect can soak up).
    fit_signals : tuple of str
        Signals of the screen, the effect-only fits, the refits and the paired reference
        (default p and ωm, see :data:`FIT_SIGNALS_REASON`).
    """

    alpha: float = 0.01
    min_improvement: float = 0.05
    n_leaders: int = 4
    max_effects: int = 3
    max_nfev: int | None = None
    max_tau: int = 1000
    candidates: tuple[str, ...] | None = None
    signals: tuple[str, ...] = ("p",)
    fit_signals: tuple[str, ...] = ("p", "n_m")


#: Why the screen and the refits leave the pump speed out by default.
FIT_SIGNALS_REASON = (
    "the pump speed of the complete model is set by the black-box Td model, fitted on the "
    "probable Td of eq 6.3, which is computed with the commanded displacement Dp(ip); an effect "
    "that changes the displacement in use (override, sag, lag, delay) makes the model's pump "
    "torque Dp_used*dp/eta_tp depart from what that Td model was fitted to balance, so the "
    "simulated omega_p moves by the torque difference over the pump friction even when the "
    "effect is the right one; omega_p then measures the Td model's basis, not the effect"
)


@dataclass
class CandidateRecord:
    """One candidate in one round: screen, effect-only fit, refit, test.

    Attributes
    ----------
    name : str
        Effect name.
    round : int
        Round, from 1.
    score : float
        Screen score: the best probe's signature ρ² [1].
    regressor_corr : float
        Mean correlation of the hand-made regressor with the pressure residual [1].
    identifiable : bool
    reason : str
        Why not identifiable.
    probe : dict
        The probe values of least residual cost (user units).
    params : dict
        Free parameter -> ``{"value", "std_error", "unit"}`` of the deciding trial.
    test : AcceptanceTest or None
        The deciding trial's test (None: not refitted).
    accepted : bool
    refit_time : float
        Wall time of the refit [s].
    v_all : (float, float) or None
        Held-out V summed over the fit signals, of the reference and of the trial [1].
    held_out_bic : float
        Held-out BIC over the fit signals of the deciding trial.
    effect_only : dict
        The effect-only fit's values of the free parameters (user units).
    effect_only_gain : float
        Relative fall of the training V over the fit signals in the effect-only fit [1].
    stage : str
        The deciding trial: ``"effect_only"`` or ``"refit"``.
    """

    name: str
    round: int
    score: float
    regressor_corr: float
    identifiable: bool
    reason: str = ""
    probe: dict[str, float] = field(default_factory=dict)
    params: dict[str, dict[str, float]] = field(default_factory=dict)
    test: AcceptanceTest | None = None
    accepted: bool = False
    refit_time: float = 0.0
    v_all: tuple[float, float] | None = None
    held_out_bic: float = float("nan")
    effect_only: dict[str, float] = field(default_factory=dict)
    effect_only_gain: float = 0.0
    stage: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "round": self.round,
            "score": _f(self.score),
            "regressor": REGRESSORS.get(self.name, ""),
            "regressor_corr": _f(self.regressor_corr),
            "identifiable": self.identifiable,
            "reason": self.reason,
            "probe": self.probe,
            "params": self.params,
            "accepted": self.accepted,
            "test": None if self.test is None else jsonable(self.test.to_dict()),
            "refit_time": self.refit_time,
            "v_fit_signals": None if self.v_all is None else list(self.v_all),
            "held_out_bic": _f(self.held_out_bic),
            "effect_only": self.effect_only,
            "effect_only_gain": _f(self.effect_only_gain),
            "stage": self.stage,
        }


@dataclass
class DiscoveryReport:
    """What :func:`~.workflow.discover` returns.

    Attributes
    ----------
    accepted : list of str
        Effect names in the order accepted.
    effects : list of str
        Spec strings of the final model's effects (estimated values).
    candidates : list of CandidateRecord
        Per candidate its deciding record (the round it was accepted in, else its last).
    rounds : list of list of CandidateRecord
        Every round's records.
    fit_before, fit_after : dict
        Per run, per signal (``p``, ``n_p``, ``n_m``) free-run fit % of the nominal and the
        final model.
    train, held_out : list of str
    localisation : dict
        :func:`~.localise.locate_residuals` of the nominal model.
    localisation_after : dict
        The same of the final model.
    signature : str or None
        Description of the residual's signature when nothing was accepted.
    notes : list of str
    time : float
        Wall time [s].
    nominal, final : dict
        Estimates and standard errors of the nominal and the final model.
    effect_values : dict
        The final model's effects: name -> parameter -> value (user units, as
        ``[greybox.effects]`` takes them), the configured ones included.
    configured : list of str
        The effects that came from ``[greybox.effects]`` (in the nominal model, not searched for).
    traces : dict
        Per run ``t`` [s] and per signal the measured, nominal and final free-run trace (SI).
    """

    accepted: list[str]
    effects: list[str]
    candidates: list[CandidateRecord]
    rounds: list[list[CandidateRecord]]
    fit_before: dict[str, dict[str, float]]
    fit_after: dict[str, dict[str, float]]
    train: list[str]
    held_out: list[str]
    localisation: dict[str, Any]
    localisation_after: dict[str, Any]
    signature: str | None
    notes: list[str]
    time: float
    nominal: dict[str, Any] = field(default_factory=dict)
    final: dict[str, Any] = field(default_factory=dict)
    effect_values: dict[str, dict[str, float]] = field(default_factory=dict)
    configured: list[str] = field(default_factory=list)
    traces: dict[str, dict[str, np.ndarray]] = field(default_factory=dict, repr=False)

    def median_fit(self, which: str = "after") -> dict[str, float | None]:
        """Median held-out fit % per signal.

        Parameters
        ----------
        which : {"before", "after"}
            The model before or after discovery.
        """
        fits = self.fit_after if which == "after" else self.fit_before
        out = {}
        for k in SIGNAL_KEYS:
            v = [
                fits[r][k]
                for r in self.held_out
                if fits[r].get(k) is not None and np.isfinite(fits[r][k])
            ]
            out[k] = float(np.median(v)) if v else None
        return out

    def ranked(self) -> list[CandidateRecord]:
        """The candidates, accepted first, then by held-out improvement, then by screen score."""
        return sorted(self.candidates, key=_rank_key)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: ``accepted``, ``candidates`` (ranked), ``fit_before``/``fit_after``
        (median held-out fit %), the rounds, the localisations, the criterion, ..."""
        return jsonable(
            {
                "accepted": list(self.accepted),
                "effects": list(self.effects),
                "effect_values": {n: dict(v) for n, v in self.effect_values.items()},
                "configured": list(self.configured),
                "candidates": [c.to_dict() for c in self.ranked()],
                "fit_before": self.median_fit("before"),
                "fit_after": self.median_fit("after"),
                "fit_before_per_run": self.fit_before,
                "fit_after_per_run": self.fit_after,
                "train": self.train,
                "held_out": self.held_out,
                "rounds": [[c.to_dict() for c in r] for r in self.rounds],
                "localisation": self.localisation,
                "localisation_after": self.localisation_after,
                "signature": self.signature,
                "notes": self.notes,
                "nominal": self.nominal,
                "final": self.final,
                "criterion": ACCEPTANCE_CRITERION,
                "time": self.time,
            }
        )

    def to_pandas(self):
        """The ranked candidate table (one row per candidate, its deciding round; pandas
        imported only here)."""
        import pandas as pd

        rows = []
        for c in self.ranked():
            t = c.test
            rows.append(
                {
                    "candidate": c.name,
                    "round": c.round,
                    "screen_rho2": c.score,
                    "regressor_corr": c.regressor_corr,
                    "identifiable": c.identifiable,
                    "improvement": None if t is None else t.improvement,
                    "p_value": None if t is None else t.p_value,
                    "delta_bic": None if t is None else t.delta_bic,
                    "accepted": c.accepted,
                    "params": ", ".join(
                        f"{k}={v['value']:.4g}±{v['std_error']:.2g}" for k, v in c.params.items()
                    ),
                }
            )
        return pd.DataFrame(rows).set_index("candidate")


def _rank_key(c: CandidateRecord):
    """Accepted first, then by held-out improvement, then by screen score."""
    imp = c.test.improvement if c.test is not None and np.isfinite(c.test.improvement) else -np.inf
    return (not c.accepted, -imp, -c.score)


def _f(x):
    """``x`` as a float, None when missing or not finite."""
    return None if x is None or not np.isfinite(x) else float(x)
