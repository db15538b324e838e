"""The screen: how well each candidate's *signature* explains the residual.

The signature of a candidate is the change of the simulated fit signals when its effect is
switched on in the current model at a few probe values (one parallel batch simulation per
training run). The screen score is the squared correlation ρ² of the training residual with
that signature, counted only when the signature points the right way
(:func:`~.acceptance.signature_score`). A hand-made regressor's correlation with the pressure
residual is reported beside it for reading (:func:`~.candidates.regressor`).
"""

from __future__ import annotations

import numpy as np

from ...physics.effects import EFFECTS, effect_vector
from .acceptance import signature_score
from .candidates import CANDIDATES, regressor
from .model import Criterion, ModelState, RunSplit, Simulator
from .report import CandidateRecord

__all__ = ["screen"]


def screen(
    name: str,
    state: ModelState,
    sims: dict[str, np.ndarray],
    *,
    split: RunSplit,
    sim: Simulator,
    crit: Criterion,
    round_no: int,
) -> CandidateRecord:
    """Screen candidate ``name`` against the current model ``state`` (its simulations ``sims``)
    on the training runs of ``split``; the record of round ``round_no`` (from 1) with the best
    probe's score and the probe of least residual cost.

    Parameters
    ----------
    name : str
        Effect name.
    state : ModelState
        The current model.
    sims : mapping of str -> ndarray (n, 3)
        Free-run states of each run (ωp, ωm [rad/s], p [Pa]).
    split : RunSplit
        Training and held-out runs.
    sim : Simulator
    crit : Criterion
    round_no : int
        Discovery round, from 1.
    """
    cand = CANDIDATES[name]
    probes = cand.probes(split.p_bar)
    resid = np.concatenate(
        [crit.normalised_error(sims[n], n)[:, crit.fit_cols].ravel() for n in split.train]
    )
    signatures, stable = _signatures(name, probes, state, sims, split, sim, crit)
    scores, costs = [], []
    for i in range(len(probes)):
        sig = np.concatenate(signatures[i])
        # A probe whose simulation (or the model's own) left the physical envelope carries no
        # evidence.
        if not (stable[i] and np.all(np.isfinite(sig))):
            scores.append(0.0)
            costs.append(float("inf"))
            continue
        scores.append(signature_score(resid, sig))
        costs.append(float(np.sum((resid + sig) ** 2)))
    best = int(np.argmin(costs))
    return CandidateRecord(
        name=name,
        round=round_no,
        score=float(max(scores)),
        regressor_corr=_regressor_corr(name, sims, split, crit),
        identifiable=cand.identifiable,
        reason=cand.reason,
        probe={k: float(v) for k, v in probes[best].items()},
    )


def _signatures(name, probes, state, sims, split, sim, crit):
    """Per probe the normalised change of the fit signals on each training run, and whether
    every probe's simulation stayed inside the physical envelope throughout."""
    effs = np.array(
        [effect_vector([*state.effect_objects(), EFFECTS[name](**pv)]) for pv in probes]
    )
    r = state.result
    thetas = np.tile(r.params.to_vector(), (len(probes), 1))
    pumps = np.tile(sim.pump(r), (len(probes), 1))
    fc = crit.fit_cols
    parts: list[list[np.ndarray]] = [[] for _ in probes]
    stable = np.ones(len(probes), dtype=bool)
    for n in split.train:
        x, _, valid = sim.setup(n).run_checked(
            np.ascontiguousarray(thetas), np.ascontiguousarray(effs), np.ascontiguousarray(pumps)
        )
        stable &= valid == x.shape[1]
        for i in range(len(probes)):
            parts[i].append(((x[i, 1:, :3] - sims[n][1:]) * crit.inv[None, :])[:, fc].ravel())
    return parts, stable


def _regressor_corr(name, sims, split, crit) -> float:
    """Mean correlation over the training runs of the hand-made regressor with the normalised
    pressure error (NaN when no run has both varying)."""
    rc = []
    for n in split.train:
        reg = regressor(name, split.runs[n].signals, split.inputs[n].dt)[1:]
        e = crit.normalised_error(sims[n], n)[:, 2]
        if reg.std() > 0 and e.std() > 0:
            rc.append(float(np.corrcoef(reg, e)[0, 1]))
    return float(np.mean(rc)) if rc else float("nan")
