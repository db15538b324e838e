"""Fitted black-box models in terms of the raw SI signals, for use outside hstid.

hstid estimates every black-box model on normalised signals, ũ_j = (u_j − ū_j)/s_j and
ỹ = (y − ȳ)/s_y (:class:`~hstid.estimators.scaling.ScaledModel`). The functions here fold
that normalisation into the coefficients, so that the model reads as an equation in y and
u_j in their SI units (Ljung 1999, eq. 4.33 for the polynomial forms; Billings 2013, §3.2
for the NARX terms), the lags in samples. :func:`in_si` gives, by the model's family:

* ARX, ARMAX, OE: ``A(q) y(t) = Σ_j B_j(q)/F_j(q) u_j(t) + k +
  C(q)/D(q) e(t)`` with ``B_j^SI = (s_y/s_j) B_j`` (A, C, D, F are unchanged) and the
  constant ``k = A(1) ȳ − Σ_j B_j^SI(1)/F_j(1) ū_j``; ``B_j`` holds the delay as ``nk_j``
  leading zeros (MATLAB ``idpoly``'s convention).
* polynomial NARX: every product of normalised factors expanded into
  monomials of the SI signals and the coefficients of equal monomials summed.
* neural NARX: the weights as trained, with the one affine map from
  each SI regressor to the network's input and from its output to SI (the fit's
  normalisation and the network's own composed).

Each returns plain data (floats, lists, strings): the equation in words, the signals with
their units, the coefficients with theirs.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from .narx import NarxModel
from .neural import NeuralNarxModel
from .polynomial import PolynomialModel
from .scaling import ScaledModel

__all__ = ["in_si", "monomial_name"]

#: The polynomial model's equations, in words (q⁻¹ the backward shift by one sample).
POLYNOMIAL_EQUATION = "A(q) y(t) = sum_j B_j(q)/F_j(q) u_j(t) + k + C(q)/D(q) e(t)"
POLYNOMIAL_DEVIATION = "A(q) (y(t) - y0) = sum_j B_j(q)/F_j(q) (u_j(t) - u0_j) + C(q)/D(q) e(t)"


def in_si(
    model: ScaledModel,
    units: Mapping[str, str],
    *,
    inputs: Sequence[str],
    output: str,
    std_errors: Mapping[str, float | None] | None = None,
    noise_variance: float | None = None,
) -> dict[str, Any]:
    """The model in SI terms, by its family (module docstring; what each form holds:
    :func:`_polynomial_in_si`, :func:`_narx_in_si`, :func:`_network_in_si`).

    Parameters
    ----------
    model : ScaledModel
        A fitted model (a PolynomialModel, NarxModel or NeuralNarxModel) and the normalisation
        it was estimated on.
    units : mapping of str -> str
        SI unit of each signal name (``"dp" -> "Pa"``).
    inputs : sequence of str
        Names of the input signals, in the model's order.
    output : str
        Name of the output signal.
    std_errors : mapping of str -> float, optional
        Standard errors of the normalised parameters by name (a polynomial model's ``a1``,
        ``b2_1``; a NARX term's name) [1]; not used for a neural NARX.
    noise_variance : float, optional
        Variance of the estimation residual in normalised units [1]; not used for a neural
        NARX.
    """
    inner = model.inner
    args = (model, units, list(inputs), output)
    if isinstance(inner, PolynomialModel):
        return _polynomial_in_si(*args, std_errors=std_errors, noise_variance=noise_variance)
    if isinstance(inner, NarxModel):
        return _narx_in_si(*args, std_errors=std_errors, noise_variance=noise_variance)
    if isinstance(inner, NeuralNarxModel):
        return _network_in_si(*args)
    raise TypeError(f"no SI form for a {type(inner).__name__}")


def _polynomial_in_si(
    model: ScaledModel,
    units: Mapping[str, str],
    inputs: Sequence[str],
    output: str,
    *,
    std_errors: Mapping[str, float | None] | None = None,
    noise_variance: float | None = None,
) -> dict[str, Any]:
    """:func:`in_si` of an ARX, ARMAX or OE model (its parameters there): the model as
    ``A(q) y(t) = Σ_j B_j(q)/F_j(q) u_j(t) + k + C(q)/D(q) e(t)`` in SI (module docstring).

    Returns
    -------
    dict
        ``A`` (na+1,), ``B`` (n_inputs rows of ``nk_j`` zeros then ``b_j`` [unit of y / unit of
        u_j]), ``C``, ``D``, ``F`` (n_inputs rows), ``nk`` [samples], ``k`` [unit of y], the
        operating point ``u0``, ``y0`` of the deviation form, ``noise_variance`` [unit of y
        squared], and ``coefficients``: each parameter by its estimator's name with value,
        unit and standard error in SI.
    """
    p: PolynomialModel = model.inner
    norm = model.norm
    gain = norm.y_scale / np.asarray(norm.u_scale, dtype=float)
    b_si = [np.asarray(bj) * g for bj, g in zip(p.b, gain)]
    y_unit = units.get(output, "")
    u_units = [units.get(i, "") for i in inputs]
    dc = [bj.sum() / fj.sum() if fj.sum() != 0 else np.nan for bj, fj in zip(b_si, p.f)]
    k = p.a.sum() * norm.y_mean - float(np.dot(dc, norm.u_mean))
    scale = _parameter_scales(p, gain, u_units)
    coefficients = [
        {
            "name": name,
            "value": float(v * s),
            "unit": _ratio(y_unit, unit) if unit else "1",
            "std_error": None if se is None or not np.isfinite(se) else float(se * s),
        }
        for name, v, (s, unit), se in zip(
            p.param_names, p.params, scale, _by_name(std_errors, p.param_names)
        )
    ]
    return {
        "family": p.family,
        "equation": POLYNOMIAL_EQUATION,
        "deviation_equation": POLYNOMIAL_DEVIATION,
        "output": {"name": output, "unit": y_unit},
        "inputs": [{"name": i, "unit": u} for i, u in zip(inputs, u_units)],
        "A": p.a.tolist(),
        "B": [np.r_[np.zeros(nk), bj].tolist() for nk, bj in zip(p.nk, b_si)],
        "C": p.c.tolist(),
        "D": p.d.tolist(),
        "F": [fj.tolist() for fj in p.f],
        "nk": list(p.nk),
        "k": None if not np.isfinite(k) else float(k),
        "k_unit": y_unit,
        "u0": [float(x) for x in norm.u_mean],
        "y0": float(norm.y_mean),
        "noise_variance": None
        if noise_variance is None
        else float(noise_variance) * norm.y_scale**2,
        "noise_variance_unit": f"({y_unit})^2",
        "coefficients": coefficients,
        "notes": [
            "q^-1 is the backward shift by one sample; B_j holds the delay nk_j as leading zeros",
            "k is exact with F = 1 (ARX, ARMAX); with F != 1 it is the constant the deviation "
            "form gives in steady state (the branches' initial states aside)",
        ],
    }


def _narx_in_si(
    model: ScaledModel,
    units: Mapping[str, str],
    inputs: Sequence[str],
    output: str,
    *,
    std_errors: Mapping[str, float | None] | None = None,
    noise_variance: float | None = None,
) -> dict[str, Any]:
    """:func:`in_si` of a polynomial NARX model (its parameters there): the model as
    ``y(k) = Σ_m c_m · Π_(s,l) s(k − l)`` in SI signals, the normalised terms expanded and
    equal monomials summed.

    Returns
    -------
    dict
        ``terms``: each monomial's name (``"T_d(k-1)*dp(k)"``, ``"const"``), coefficient
        [unit of y over the product of its factors' units], unit and ``factors`` (signal name,
        lag [samples]); ``term_signal``, ``term_lag`` (n_terms, degree): each factor's signal
        (0 the output, j the j-th input, -1 none) and lag, for a simulator; ``max_lag``
        [samples]; and the ``normalised`` terms as estimated, with their standard errors.
    """
    m: NarxModel = model.inner
    norm = model.norm
    means = [norm.y_mean, *np.asarray(norm.u_mean, dtype=float)]
    scales = [norm.y_scale, *np.asarray(norm.u_scale, dtype=float)]
    collected: dict[tuple[tuple[int, int], ...], float] = {(): norm.y_mean}
    for theta, tv, tl in zip(m.theta, m.term_vars, m.term_lags):
        factors = [(int(v), int(lag)) for v, lag in zip(tv, tl) if v >= 0]
        for key, c in _expanded(factors, means, scales):
            collected[key] = collected.get(key, 0.0) + norm.y_scale * theta * c
    names = [output, *inputs]
    y_unit = units.get(output, "")
    keys = sorted(collected, key=lambda f: (len(f), f))
    degree = max(1, *(len(f) for f in keys))
    term_signal = -np.ones((len(keys), degree), dtype=int)
    term_lag = -np.ones((len(keys), degree), dtype=int)
    for i, key in enumerate(keys):
        for j, (v, lag) in enumerate(key):
            term_signal[i, j], term_lag[i, j] = v, lag
    terms = [
        {
            "term": monomial_name(key, names),
            "value": float(collected[key]),
            "unit": _ratio(y_unit, _product_unit([units.get(names[v], "") for v, _ in key])),
            "factors": [[names[v], lag] for v, lag in key],
        }
        for key in keys
    ]
    se = _by_name(std_errors, m.term_names)
    return {
        "family": "narx",
        "equation": "y(k) = sum_m c_m * prod over the factors (s, l) of term m of s(k - l)",
        "output": {"name": output, "unit": y_unit},
        "inputs": [{"name": i, "unit": units.get(i, "")} for i in inputs],
        "max_lag": int(m.max_lag),
        "terms": terms,
        "term_signal": term_signal.tolist(),
        "term_lag": term_lag.tolist(),
        "noise_variance": None
        if noise_variance is None
        else float(noise_variance) * norm.y_scale**2,
        "noise_variance_unit": f"({y_unit})^2",
        "normalised": {
            "terms": m.term_names,
            "theta": m.theta.tolist(),
            "std_errors": [None if s is None or not np.isfinite(s) else float(s) for s in se],
            **_normalisation_record(model, inputs),
        },
        "notes": [
            "lags in samples; the first max_lag outputs of a free run are the measurement",
            "c_m in SI: the normalised terms expanded; their standard errors are those of the "
            "normalised theta (the expansion mixes them)",
        ],
    }


def _network_in_si(
    model: ScaledModel, units: Mapping[str, str], inputs: Sequence[str], output: str
) -> dict[str, Any]:
    """:func:`in_si` of a neural NARX model (its parameters there): the layers as trained and
    the affine maps that take each SI regressor to the network's input,
    ``x = (r − offset)/scale``, and its output to SI, ``y = output_offset + output_scale · z``.

    Returns
    -------
    dict
        ``regressors`` in the network's input order (the output lags, then each input's
        lags ascending) with name, signal, lag [samples], unit, offset [the signal's unit]
        and scale; ``layers``: ``W`` (n_out, n_in), ``b`` (n_out,), ``activation`` (the last
        layer linear); ``output_offset``, ``output_scale`` [unit of y]; ``max_lag`` [samples].
    """
    net: NeuralNarxModel = model.inner
    norm = model.norm
    y_off = norm.y_mean + norm.y_scale * net.y_mean
    y_sc = norm.y_scale * net.y_std
    u_off = np.asarray(norm.u_mean) + np.asarray(norm.u_scale) * net.u_mean
    u_sc = np.asarray(norm.u_scale) * net.u_std
    names = [output, *inputs]
    regressors = [(0, lag) for lag in range(1, net.ny + 1)]
    for j, (nu, nk) in enumerate(zip(net.nu, net.nk)):
        regressors += [(j + 1, nk + i) for i in range(nu)]
    rows = []
    for v, lag in regressors:
        off, sc = (y_off, y_sc) if v == 0 else (u_off[v - 1], u_sc[v - 1])
        rows.append(
            {
                "name": monomial_name(((v, lag),), names),
                "signal": names[v],
                "lag": lag,
                "unit": units.get(names[v], ""),
                "offset": float(off),
                "scale": float(sc),
            }
        )
    last = len(net.weights) - 1
    return {
        "family": "nn",
        "equation": "y(k) = output_offset + output_scale * z, z = W_L h_(L-1) + b_L, "
        "h_i = act(W_i h_(i-1) + b_i), h_0 = (regressor - offset) / scale",
        "output": {"name": output, "unit": units.get(output, "")},
        "inputs": [{"name": i, "unit": units.get(i, "")} for i in inputs],
        "max_lag": int(net.max_lag),
        "regressors": rows,
        "layers": [
            {
                "W": w.tolist(),
                "b": b.tolist(),
                "activation": "linear" if i == last else net.activation,
            }
            for i, (w, b) in enumerate(zip(net.weights, net.biases))
        ],
        "output_offset": float(y_off),
        "output_scale": float(y_sc),
        "notes": ["lags in samples; the first max_lag outputs of a free run are the measurement"],
    }


def monomial_name(factors: Sequence[tuple[int, int]], names: Sequence[str]) -> str:
    """``"T_d(k-1)*dp(k)^2"`` for the factors ``(signal, lag)`` (signal 0 the output, j the
    j-th input, named by ``names``); ``"const"`` for none. Factors in the order given; a
    repeated factor is written once with its power.

    Parameters
    ----------
    factors : sequence of (int, int)
        Each factor's signal index and lag [samples].
    names : sequence of str
        The output's name, then the inputs'.
    """
    if not factors:
        return "const"
    parts = []
    for (v, lag), group in itertools.groupby(factors):
        power = len(list(group))
        name = f"{names[v]}(k)" if lag == 0 else f"{names[v]}(k-{lag})"
        parts.append(name if power == 1 else f"{name}^{power}")
    return "*".join(parts)


# ---- helpers --------------------------------------------------------------------------


def _expanded(factors, means, scales):
    """``Π_f (x_f − m_f)/s_f`` as ``(monomial, coefficient)`` pairs: each factor contributes
    its signal (``1/s_f``) or its constant (``−m_f/s_f``); monomials as sorted factor tuples,
    equal ones not merged here."""
    for keep in itertools.product((True, False), repeat=len(factors)):
        c, key = 1.0, []
        for (v, lag), kept in zip(factors, keep):
            c *= (1.0 if kept else -means[v]) / scales[v]
            if kept:
                key.append((v, lag))
        yield tuple(sorted(key)), c


def _parameter_scales(p: PolynomialModel, gain: np.ndarray, u_units) -> list[tuple[float, str]]:
    """Per parameter (in ``param_names`` order) the factor to SI and the unit of its input
    ("" for a dimensionless a, c, d or f coefficient)."""
    o = p.orders
    out = [(1.0, "")] * o["na"]
    for j, nbj in enumerate(o["nb"]):
        out += [(float(gain[j]), u_units[j])] * nbj
    return out + [(1.0, "")] * (o["nc"] + o["nd"] + sum(o["nf"]))


def _by_name(std_errors: Mapping[str, float | None] | None, names) -> list[float | None]:
    """The standard error of each parameter named, None where not given."""
    given = std_errors or {}
    return [None if given.get(n) is None else float(given[n]) for n in names]


def _normalisation_record(model: ScaledModel, inputs: Sequence[str]) -> dict[str, Any]:
    n = model.norm
    return {
        "normalisation": {
            "inputs": list(inputs),
            "u_mean": [float(x) for x in n.u_mean],
            "u_scale": [float(x) for x in n.u_scale],
            "y_mean": float(n.y_mean),
            "y_scale": float(n.y_scale),
        }
    }


def _ratio(numerator: str, denominator: str) -> str:
    """``"N*m/(m^3/rad)"``; the numerator alone for a dimensionless denominator."""
    if not denominator or denominator == "1":
        return numerator or "1"
    if numerator == denominator:
        return "1"
    bare = denominator if all(c not in denominator for c in "*/") else f"({denominator})"
    return f"{numerator or '1'}/{bare}"


def _product_unit(units: Sequence[str]) -> str:
    """The unit of a product of factors: equal units as a power (``"Pa^2"``)."""
    parts = []
    for unit, group in itertools.groupby(units):
        power = len(list(group))
        bare = unit if all(c not in unit for c in "*/^") else f"({unit})"
        parts.append(unit if power == 1 else f"{bare}^{power}")
    return "*".join(parts)
