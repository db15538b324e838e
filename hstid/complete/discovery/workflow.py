"""The discovery loop: localise → screen → fit alone → refit → test → accept, round after round
(the sequence of the package docstring, :mod:`hstid.complete.discovery`)."""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from ...errors import InputError
from ..model import CompleteModel, estimate_complete_model
from ...configure import hst_params_from_config
from ...units import PA_PER_BAR
from .acceptance import AcceptanceTest, acceptance_test, held_out_bic, significant_rise
from .candidates import CANDIDATES, configured_effects, effect_defaults
from .fits import EffectOnlyFit, Refitter, fit_effect_only, nominal_on_fit_signals
from .localise import SIGNAL_KEYS, describe_signature, locate_residuals
from .model import Criterion, ModelState, RunSplit, Simulator
from .report import CandidateRecord, DiscoveryOptions, DiscoveryReport
from .screen import screen

__all__ = ["discover"]

Sims = dict[str, np.ndarray]


def discover(
    runs: Mapping[str, Any],
    config,
    *,
    train: Sequence[str] | None = None,
    options: DiscoveryOptions | None = None,
    on_progress: Callable[[str], None] | None = None,
) -> DiscoveryReport:
    """Find, add and re-estimate the effects the complete model is missing.

    Estimate the nominal model, take it to the fit signals and localise its residual
    (:func:`_nominal`); then search round by round (:func:`_search`, :func:`_round`: screen,
    fit alone, refit, test, accept) and report.

    Parameters
    ----------
    runs : mapping run name -> Run
        Torque-stage runs (SI, 100 Hz), training and held-out.
    config : hstid.config.Config
        ``[greybox]`` gives the nominal free parameters, the Td family, the evaluations.
    train : sequence of str, optional
        Training runs (default ``[greybox] train``); every other run is held out.
    options : DiscoveryOptions, optional
    on_progress : callable, optional
        Called with a short message at every step.

    Returns
    -------
    DiscoveryReport

    Raises
    ------
    InputError
        Unknown training run, no held-out run, unknown candidate.
    """
    t0 = time.perf_counter()
    opt = options or DiscoveryOptions()
    say = on_progress or (lambda _m: None)
    train, held, names = _check_request(runs, list(train or config.greybox.train), opt)
    say("nominal complete model")
    stage = estimate_complete_model(runs, config, train=train)
    configured = configured_effects(config, stage.result.estimates)
    problem = _problem(runs, config, stage, train, held, opt, frozenset(configured))
    nominal = _nominal(problem, stage, configured, say)
    found = _search(problem, names, nominal.model, nominal.sims, say)
    return _report(problem, nominal, found, names, configured, t0)


@dataclass(frozen=True)
class _Problem:
    """What every round works on, fixed for the whole search."""

    split: RunSplit
    sim: Simulator
    crit: Criterion
    refitter: Refitter
    opt: DiscoveryOptions


@dataclass(frozen=True)
class _Nominal:
    """Where the search starts: the stage's complete model, the nominal model on the fit
    signals (:func:`~.fits.nominal_on_fit_signals`), its simulations and localisation, and the
    note saying which estimate it is."""

    stage: CompleteModel
    model: ModelState
    sims: Sims
    localisation: dict[str, Any]
    note: str


@dataclass
class _Found:
    """The search so far: the accepted effects, every round's records, each candidate's
    deciding record, the current model and its simulations."""

    accepted: list[str]
    rounds: list[list[CandidateRecord]]
    deciding: dict[str, CandidateRecord]
    model: ModelState
    sims: Sims


@dataclass(frozen=True)
class _Baseline:
    """What every trial of a round is tested against: the current model and the paired
    reference (the current model re-estimated the way every candidate is refitted).

    ``v0_held``: the smaller held-out V of the two; ``v_train_current``, ``v_train_reference``:
    their training V; ``w_current``, ``w_reference``: their held-out V per fit-signal column;
    ``n_eff_held``, ``n_eff_train``, ``n_eff_fit``: the effective samples of the held-out
    acceptance signals (current model), of the training ones (reference), and of each held-out
    fit signal (current model)."""

    v0_held: float
    v_train_current: float
    v_train_reference: float
    w_current: dict[int, float]
    w_reference: dict[int, float]
    n_eff_held: float
    n_eff_train: float
    n_eff_fit: dict[int, float]


@dataclass(frozen=True)
class _Trial:
    """One model tested for a candidate: ``stage`` (``"effect_only"`` or ``"refit"``), the
    model, and the training V and per-fit-signal held-out V of the model it extends."""

    stage: str
    model: ModelState
    v0_train: float
    w_ref: dict[int, float]


@dataclass(frozen=True)
class _Outcome:
    """A tested trial: its simulations, its test, its held-out BIC over the fit signals
    (infinite when not finite), and the summed held-out fit-signal V of reference and trial."""

    trial: _Trial
    sims: Sims
    test: AcceptanceTest
    bic: float
    v_all: tuple[float, float]

    @property
    def key(self) -> tuple[bool, float]:
        """Passing trials first, then the lower held-out BIC."""
        return (not self.test.accepted, self.bic)


def _check_request(
    runs: Mapping[str, Any], train: list[str], opt: DiscoveryOptions
) -> tuple[list[str], list[str], list[str]]:
    """Training runs, held-out runs and candidate names; InputError for a training run not
    given, no held-out run, an unknown candidate."""
    missing = [r for r in train if r not in runs]
    if missing:
        raise InputError(
            f"training run '{missing[0]}' is not among the runs given ({', '.join(sorted(runs))})"
        )
    held = [r for r in runs if r not in train]
    if not held:
        raise InputError(
            "discovery needs at least one held-out run: give more files than --train names"
        )
    names = list(opt.candidates or CANDIDATES)
    unknown = [n for n in names if n not in CANDIDATES]
    if unknown:
        raise InputError(
            f"unknown candidate effect '{unknown[0]}' (known: {', '.join(CANDIDATES)})"
        )
    return train, held, names


def _problem(
    runs: Mapping[str, Any],
    config,
    nominal: CompleteModel,
    train: list[str],
    held: list[str],
    opt: DiscoveryOptions,
    fixed: frozenset[str],
) -> _Problem:
    """The runs, the simulator, the criterion (scales: the nominal estimate's on the training
    runs) and the refit of a discovery."""
    gcfg = config.greybox
    inputs = {n: nominal.inputs(r) for n, r in runs.items()}
    scales = dict(nominal.result.scales)  # p, omega_p, omega_m on the training runs
    measured = {n: inputs[n].measured_states() for n in runs}  # (n, 3): ωp, ωm, p
    p_bar = np.concatenate([measured[n][:, 2] for n in train]) / PA_PER_BAR
    inv = np.array([1.0 / scales["omega_p"], 1.0 / scales["omega_m"], 1.0 / scales["p"]])
    crit = Criterion(
        measured,
        inv,
        cols=[SIGNAL_KEYS[k][0] for k in opt.signals],
        fit_cols=[SIGNAL_KEYS[k][0] for k in opt.fit_signals],
        max_tau=opt.max_tau,
    )
    # Scales for the refits: the nominal estimate's, infinite (dropped) for a signal left out.
    keys = {"p": "p", "n_p": "omega_p", "n_m": "omega_m"}
    weights = {
        keys[k]: (scales[keys[k]] if k in opt.fit_signals else math.inf) for k in SIGNAL_KEYS
    }
    refitter = Refitter(
        params0=hst_params_from_config(config),
        free=tuple(gcfg.free),
        lower=gcfg.lower,
        upper=gcfg.upper,
        nominal=nominal,
        inputs=[inputs[n] for n in train],
        fixed=fixed,
        weights=weights,
        max_nfev=opt.max_nfev or gcfg.max_evaluations,
        substeps=gcfg.substeps,
    )
    return _Problem(
        RunSplit(runs, inputs, train, held, p_bar),
        Simulator(nominal, inputs, gcfg.substeps),
        crit,
        refitter,
        opt,
    )


def _nominal(
    p: _Problem, stage: CompleteModel, configured: dict[str, dict[str, float]], say
) -> _Nominal:
    """The nominal model with the configured effects, taken to the fit signals, and localised."""
    start = ModelState(configured, dict(stage.result.estimates), stage.result)
    say("nominal model on the fit signals")
    model, note = nominal_on_fit_signals(
        start, refitter=p.refitter, sim=p.sim, crit=p.crit, split=p.split, options=p.opt
    )
    sims = p.sim.simulate(model)
    return _Nominal(stage, model, sims, locate_residuals(p.split.runs, p.crit.errors(sims)), note)


def _search(problem: _Problem, names: list[str], model: ModelState, sims: Sims, say) -> _Found:
    """Rounds until no candidate passes, none is left, or ``max_effects`` are accepted; each
    round's accepted effect (if any) stays in the model of the next."""
    opt = problem.opt
    found = _Found([], [], {}, model, sims)
    for rnd in range(opt.max_effects + 1):
        pool = [n for n in names if n not in found.model.effects]
        if not pool or len(found.accepted) >= opt.max_effects:
            break
        records, best = _round(problem, rnd + 1, pool, found.model, found.sims, say)
        found.rounds.append(records)
        for rec in records:
            if rec.name not in found.deciding or not found.deciding[rec.name].accepted:
                found.deciding[rec.name] = rec
        if best is None:
            break
        rec, outcome = best
        rec.accepted = True
        found.accepted.append(rec.name)
        found.model, found.sims = outcome.trial.model, outcome.sims
        say(f"accepted {rec.name}: held-out V {rec.test.v0:.4g} -> {rec.test.v1:.4g}")
    return found


def _round(
    problem: _Problem, round_no: int, pool: list[str], model: ModelState, sims: Sims, say
) -> tuple[list[CandidateRecord], tuple[CandidateRecord, _Outcome] | None]:
    """One round: screen every candidate of ``pool``, fit each screened one alone, refit the
    leaders beside the paired reference, test; the records and the best passing candidate."""
    p = problem
    say(f"round {round_no}: screening {len(pool)} candidates")
    records = [
        screen(n, model, sims, split=p.split, sim=p.sim, crit=p.crit, round_no=round_no)
        for n in pool
    ]
    say(f"round {round_no}: effect-only fits")
    alone = _fit_alone(records, model, sims, p)
    leaders = _leaders(records, p.opt.n_leaders)
    say(f"round {round_no}: paired reference")
    base = _baseline(p, model, sims, bool(leaders))
    best = None
    for rec in leaders:
        say(f"round {round_no}: refitting {rec.name}")
        outcome = _refit_and_test(p, rec, model, alone.get(rec.name), base)
        if rec.test.accepted and (best is None or rec.held_out_bic < best[0].held_out_bic):
            best = (rec, outcome)
    return records, best


def _fit_alone(
    records: list[CandidateRecord], model: ModelState, sims: Sims, p: _Problem
) -> dict[str, EffectOnlyFit]:
    """The effect-only fit of every identifiable candidate with a positive screen score; its
    values and gain recorded in the candidate's record."""
    out = {}
    for rec in records:
        if not (rec.identifiable and rec.score > 0):
            continue
        fit = fit_effect_only(
            rec.name, rec.probe, model, sims, split=p.split, sim=p.sim, crit=p.crit
        )
        if fit is not None:
            rec.effect_only, rec.effect_only_gain = fit.values, fit.gain
            out[rec.name] = fit
    return out


def _leaders(records: list[CandidateRecord], n_leaders: int) -> list[CandidateRecord]:
    """The ``n_leaders`` identifiable candidates of largest positive effect-only gain (then
    screen score)."""
    ranked = sorted(
        (r for r in records if r.identifiable and r.score > 0),
        key=lambda r: (-r.effect_only_gain, -r.score),
    )
    return [r for r in ranked if r.effect_only_gain > 0][:n_leaders]


def _baseline(p: _Problem, model: ModelState, sims: Sims, any_leader: bool) -> _Baseline:
    """The round's baseline; the paired reference is estimated only when a leader is refitted
    (else it is the current model)."""
    # Same criterion, same start as every refit: a gain is the effect's, not a new optimum of
    # the rest.
    ref = p.refitter.estimate(model.effects, model)[0] if any_leader else None
    sims_ref = p.sim.simulate(ref) if ref is not None else sims
    crit, held, train = p.crit, p.split.held, p.split.train
    return _Baseline(
        v0_held=min(crit.v(sims, held), crit.v(sims_ref, held)),
        v_train_current=crit.v(sims, train),
        v_train_reference=crit.v(sims_ref, train),
        w_current={c: crit.v(sims, held, [c]) for c in crit.fit_cols},
        w_reference={c: crit.v(sims_ref, held, [c]) for c in crit.fit_cols},
        n_eff_held=crit.n_eff(sims, held),
        n_eff_train=crit.n_eff(sims_ref, train),
        n_eff_fit={c: crit.n_eff(sims, held, [c]) for c in crit.fit_cols},
    )


def _refit_and_test(
    p: _Problem,
    rec: CandidateRecord,
    model: ModelState,
    alone: EffectOnlyFit | None,
    base: _Baseline,
) -> _Outcome | None:
    """Refit leader ``rec`` and test it twice: as its effect-only fit (the current model plus
    the effect) and as its refit (the other parameters free as well), both against
    ``base.v0_held`` on the held-out runs, the training BIC and the fit signals' rise each
    against the model the trial extends (current model, paired reference). The trial that
    passes with the lower held-out BIC over the fit signals decides: the record is completed
    from it, and it is returned (None when neither trial could be made)."""
    q = len(CANDIDATES[rec.name].free)
    values = {**effect_defaults(rec.name), **rec.probe, **rec.effect_only}
    refit, rec.refit_time = p.refitter.refit(rec.name, values, model)
    trials = []
    if alone is not None:
        trials.append(_Trial("effect_only", alone.model, base.v_train_current, base.w_current))
    if refit is not None:
        trials.append(_Trial("refit", refit, base.v_train_reference, base.w_reference))
    if not trials:
        rec.test = AcceptanceTest.refused(
            base.v0_held, float("nan"), base.n_eff_held, q, "refit failed"
        )
        return None
    chosen = min((_test(p, t, q, base) for t in trials), key=lambda o: o.key)
    rec.held_out_bic, rec.stage, rec.test, rec.v_all = (
        chosen.bic,
        chosen.trial.stage,
        chosen.test,
        chosen.v_all,
    )
    rec.params = chosen.trial.model.effect_params(rec.name)
    return chosen


def _test(p: _Problem, trial: _Trial, q: int, base: _Baseline) -> _Outcome:
    """The acceptance test of one trial, refused as well when the held-out V of a fit signal
    rises significantly over the model the trial extends."""
    crit, held, opt = p.crit, p.split.held, p.opt
    s1 = p.sim.simulate(trial.model)
    test = acceptance_test(
        base.v0_held,
        crit.v(s1, held),
        base.n_eff_held,
        q,
        v0_train=trial.v0_train,
        v1_train=crit.v(s1, p.split.train),
        n_eff_train=base.n_eff_train,
        alpha=opt.alpha,
        min_improvement=opt.min_improvement,
    )
    w1 = {c: crit.v(s1, held, [c]) for c in crit.fit_cols}
    worse = [
        k
        for k in opt.fit_signals
        if significant_rise(
            trial.w_ref[c := SIGNAL_KEYS[k][0]], w1[c], base.n_eff_fit[c], q, opt.alpha
        )
    ]
    if test.accepted and worse:
        test = replace(
            test,
            accepted=False,
            reasons=(f"held-out V of {', '.join(worse)} rises significantly",),
        )
    bic = held_out_bic(w1, base.n_eff_fit, q)
    return _Outcome(
        trial,
        s1,
        test,
        bic if np.isfinite(bic) else np.inf,
        (sum(trial.w_ref.values()), sum(w1.values())),
    )


def _report(
    p: _Problem,
    nominal: _Nominal,
    found: _Found,
    names: list[str],
    configured: dict[str, dict[str, float]],
    t0: float,
) -> DiscoveryReport:
    """The report of the search ``found`` over the candidates ``names`` from ``nominal``, with
    the residual's signature in words when nothing was accepted; ``t0`` the start
    (:func:`time.perf_counter`) [s]."""
    notes = [nominal.note, *_notes(names, configured)]
    signature = None
    if not found.accepted:
        signature = "no candidate explains the residual; its signature: " + describe_signature(
            nominal.localisation, p.split.held
        )
        notes.append(signature)
    return DiscoveryReport(
        accepted=found.accepted,
        effects=found.model.specs(),
        effect_values={n: dict(v) for n, v in found.model.effects.items()},
        configured=list(configured),
        candidates=[found.deciding[n] for n in names if n in found.deciding],
        rounds=found.rounds,
        fit_before=p.crit.fits(nominal.sims),
        fit_after=p.crit.fits(found.sims),
        train=p.split.train,
        held_out=p.split.held,
        localisation=nominal.localisation,
        localisation_after=locate_residuals(p.split.runs, p.crit.errors(found.sims)),
        signature=signature,
        notes=notes,
        time=time.perf_counter() - t0,
        nominal={
            "estimates": dict(nominal.model.estimates),
            "std_errors": dict(nominal.model.result.std_errors),
            "stage_estimates": dict(nominal.stage.result.estimates),
        },
        final={
            "estimates": dict(found.model.estimates),
            "std_errors": dict(found.model.result.std_errors),
            "effects": found.model.specs(),
        },
        traces=_traces(p.split, p.crit, nominal.sims, found.sims),
    )


def _notes(names: list[str], configured: Mapping[str, Any]) -> list[str]:
    """Why a searched candidate cannot be identified; which effects came configured."""
    notes = [f"{n}: {CANDIDATES[n].reason}" for n in names if not CANDIDATES[n].identifiable]
    if configured:
        notes.append(
            "in the nominal model from [greybox.effects], not searched for: "
            + ", ".join(configured)
        )
    return notes


def _traces(split: RunSplit, crit: Criterion, before: Sims, after: Sims):
    """Per run ``t`` [s] and per signal key the measured, nominal and final trace (SI)."""
    out = {}
    for n in split.runs:
        out[n] = {"t": split.inputs[n].t}
        for k, (c, _, _) in SIGNAL_KEYS.items():
            out[n][f"{k}/measured"] = crit.measured[n][:, c]
            out[n][f"{k}/before"] = before[n][:, c]
            out[n][f"{k}/after"] = after[n][:, c]
    return out
