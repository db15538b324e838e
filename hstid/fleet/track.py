"""Wear-sensitive parameters of one run, their trend on a machine, and the alarm rule.

Flow balance (thesis §3, eqs 3.8, 3.15). Where the pressure is steady the hose's compliance
flow ``(V/β)·dp/dt`` vanishes, and what the pump delivers is what the motor swallows plus the
internal leakage::

    s · Dp·ωp·ηvp(Dp, ωp)  =  Dm·ωm / ηvm(Dm, ωm)  +  c · Δp

with ``ηvp``, ``ηvm`` the config's tables (Tables 6.1, 6.2), ``s`` = ``eta_vp_scale`` [1] a factor
on the pump's table (1: the table) and ``c`` = ``leakage_coeff`` [m³/(s·Pa)] a laminar leakage
conductance. Both enter linearly: one least-squares fit per run.

Identifiability: ``s`` multiplies the pump's table flow, which follows displacement and speed;
``c`` multiplies Δp, which follows the load (slopes, stumps, the gear). They separate when Δp
moves independently of the pump flow within the run's steady segments, as the load on a track
does at a constant pedal; on a single operating point (one flow, one pressure) they are
confounded, and their correlation (:attr:`RunEstimate.correlation`) goes to -1 with standard
errors that say so. A bias of the tables or of the current-to-displacement map is absorbed
into ``s`` and is the same run after run on one machine: the trend, not the level, is the
signal.

Swashplate lag (§2.3). In steady segments the displacement is held and a lag does not enter the
balance; where the command moves it does. With the pump's displacement following its command
through a first-order lag ``τ`` = ``swashplate_lag`` [s], the actual displacement is
``Dp − τ·dDp/dt`` to first order, and the balance with the hose's compliance flow (eq 3.15)::

    Dm·ωm / ηvm + c · Δp + (V/β) · dΔp/dt − s · Dp·ωp·ηvp  =  −τ · s · (dDp/dt)·ωp·ηvp

gives ``τ`` by least squares over the samples where the command moves (:class:`TransientSettings`),
with ``s`` and ``c`` from the steady fit and V/β the config's; the fit runs the command through
the exact lag (:func:`first_order_lag`), of which the right-hand side is the expansion. Only
runs whose pedal changes (the speed steps of runs 8 and 9, §5.2.2) carry it; a run at a
constant pedal gives NaN. The level absorbs the filters' smoothing of the speeds; again the
trend is the signal.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import minimize_scalar
from scipy.signal import lfilter

from ..physics.maps import bilinear

__all__ = [
    "TRACKED",
    "SteadySettings",
    "TransientSettings",
    "FlowTables",
    "RunEstimate",
    "Trend",
    "AlarmRule",
    "steady_mask",
    "estimate_flow_balance",
    "weighted_trend",
    "track_alarm",
]

#: The tracked parameters with their units.
TRACKED = {"eta_vp_scale": "1", "leakage_coeff": "m3/(s*Pa)", "swashplate_lag": "s"}
#: The parameters of the steady flow balance (the rest come from the transients).
STEADY = ("eta_vp_scale", "leakage_coeff")


@dataclass(frozen=True)
class SteadySettings:
    """Which samples count as steady for the flow balance.

    Attributes
    ----------
    max_dp_rate : float
        Largest |dΔp/dt| [Pa/s], after smoothing over ``smooth_s``.
    max_disp_rate : float
        Largest |dDp/dt| relative to the pump's largest tabulated displacement [1/s].
    min_disp_fraction : float
        Smallest pump displacement, as a fraction of its largest tabulated one [1].
    min_omega_p, min_omega_m : float
        Smallest pump and motor speeds [rad/s] (speeds read, not near standstill).
    dp_range : tuple of float
        Δp window [Pa]: above the charge level, below the 300-bar override (§6.1.1).
    smooth_s : float
        Moving-average window of the derivatives [s].
    min_samples : int
        Fewest steady samples for an estimate.
    """

    max_dp_rate: float = 20.0e5
    max_disp_rate: float = 0.2
    min_disp_fraction: float = 0.15
    min_omega_p: float = 50.0
    min_omega_m: float = 10.0
    dp_range: tuple[float, float] = (20.0e5, 280.0e5)
    smooth_s: float = 0.25
    min_samples: int = 200


@dataclass(frozen=True)
class TransientSettings:
    """Which samples carry the swashplate's lag: the pump command moving, the flows read.

    Attributes
    ----------
    min_disp_rate : float
        Smallest |dDp/dt| relative to the pump's largest tabulated displacement [1/s].
    smooth_s : float
        Moving-average window of the derivatives [s].
    min_samples : int
        Fewest such samples (the command moving, the flows read) for an estimate.
    after_s : float
        Samples after the command stops moving that still count [s]: the displacement catches
        up within a few lags.
    max_lag : float
        Upper end of the lag's search [s].
    hac_window_s : float
        Window of the standard error's autocorrelation correction [s]: as long as the filtered
        speeds stay correlated (their cut-offs of 2.5–5 Hz, zero-phase, Appendix C.3).
    """

    min_disp_rate: float = 0.05
    smooth_s: float = 0.1
    min_samples: int = 50
    after_s: float = 0.5
    max_lag: float = 1.0
    hac_window_s: float = 0.5


@dataclass(frozen=True)
class FlowTables:
    """The volumetric-efficiency tables of the flow balance, SI (Tables 6.1, 6.2).

    ``vp_disp``/``vm_disp`` [m³/rad] are the row axes, ``vp_speed``/``vm_speed`` [rad/s] the
    column axes, ``eta_vp``/``eta_vm`` [1] the values.
    """

    vp_disp: np.ndarray
    vp_speed: np.ndarray
    eta_vp: np.ndarray
    vm_disp: np.ndarray
    vm_speed: np.ndarray
    eta_vm: np.ndarray


@dataclass(frozen=True)
class RunEstimate:
    """One run's flow-balance estimate.

    Attributes
    ----------
    values, std_errors : dict of str -> float
        ``eta_vp_scale`` [1] and ``leakage_coeff`` [m³/(s·Pa)], NaN when too few samples are
        steady; ``swashplate_lag`` [s], NaN when too few samples have the command moving (or
        the steady fit failed).
    correlation : float
        Correlation of the two steady estimates (near -1: confounded).
    n_steady : int
        Samples of the steady fit.
    steady_fraction : float
        Their share of the run.
    n_transient : int
        Samples of the lag's fit.
    """

    values: dict[str, float]
    std_errors: dict[str, float]
    correlation: float
    n_steady: int
    steady_fraction: float
    n_transient: int = 0

    @property
    def ok(self) -> bool:
        """Whether the run gave the steady flow balance."""
        return all(math.isfinite(self.values[k]) for k in STEADY)

    def has(self, parameter: str) -> bool:
        """Whether the run estimated ``parameter`` (a finite value and standard error)."""
        v, s = self.values.get(parameter, math.nan), self.std_errors.get(parameter, math.nan)
        return math.isfinite(v) and math.isfinite(s)


def steady_mask(
    D_p, omega_p, omega_m, dp, fs: float, d_max: float, settings: SteadySettings = SteadySettings()
) -> np.ndarray:
    """Samples where the pressure and the pump displacement are steady and the flows are read
    (see :class:`SteadySettings`); ``D_p`` [m³/rad], speeds [rad/s], ``dp`` = Δp [Pa], ``fs``
    [Hz], ``d_max`` the pump's largest displacement [m³/rad]."""
    s = settings
    width = max(1, int(round(s.smooth_s * fs)))
    dp_rate = _smoothed(np.gradient(dp) * fs, width)
    d_rate = _smoothed(np.gradient(D_p) * fs, width)
    return (
        (np.abs(dp_rate) < s.max_dp_rate)
        & (np.abs(d_rate) < s.max_disp_rate * d_max)
        & (D_p > s.min_disp_fraction * d_max)
        & (omega_p > s.min_omega_p)
        & (np.abs(omega_m) > s.min_omega_m)
        & (dp > s.dp_range[0])
        & (dp < s.dp_range[1])
    )


def estimate_flow_balance(
    D_p,
    D_m,
    omega_p,
    omega_m,
    dp,
    fs: float,
    tables: FlowTables,
    settings: SteadySettings = SteadySettings(),
    *,
    compliance: float | None = None,
    transient: TransientSettings = TransientSettings(),
) -> RunEstimate:
    """Least-squares ``eta_vp_scale`` and ``leakage_coeff`` of one run, then ``swashplate_lag``
    (module docstring).

    Parameters
    ----------
    D_p, D_m : array_like (n,)
        Pump and motor displacements [m³/rad] (from the currents, §6.1.1).
    omega_p, omega_m : array_like (n,)
        Pump and motor speeds [rad/s].
    dp : array_like (n,)
        Δp = p − p_return [Pa].
    fs : float
        Sample rate [Hz].
    tables : FlowTables
    settings : SteadySettings
    compliance : float, optional
        The hose's V/β [m³/Pa] (eq 3.15); None: the lag is not estimated (NaN).
    transient : TransientSettings

    Returns
    -------
    RunEstimate
        Standard errors heteroscedasticity-consistent (HC1: a flow's noise grows with the flow),
        inflated by ``(1+ρ)/(1−ρ)`` for the residuals' lag-one autocorrelation ρ (neighbouring
        samples of a filtered run are not independent).
    """
    D_p, D_m, omega_p, omega_m, dp = (
        np.asarray(a, float) for a in (D_p, D_m, omega_p, omega_m, dp)
    )
    mask = steady_mask(D_p, omega_p, omega_m, dp, fs, float(tables.vp_disp[-1]), settings)
    n = int(mask.sum())
    if n < settings.min_samples:
        return _no_estimate(n, n / max(len(dp), 1))
    q_pump = D_p * omega_p * _eta_vp(tables, D_p, omega_p)
    q_motor = D_m * np.abs(omega_m) / _eta_vm(tables, D_m, omega_m)
    theta, cov = _least_squares(np.column_stack([q_pump[mask], -dp[mask]]), q_motor[mask])
    se = np.sqrt(np.diag(cov))
    corr = float(cov[0, 1] / (se[0] * se[1])) if se.all() else float("nan")
    values = {k: float(v) for k, v in zip(STEADY, theta)}
    std_errors = {k: float(v) for k, v in zip(STEADY, se)}
    lag, lag_se, n_transient = math.nan, math.nan, 0
    if compliance is not None:
        lag, lag_se, n_transient = _lag_estimate(
            D_p, omega_p, omega_m, dp, q_motor, values, fs, compliance, tables, settings, transient
        )
    values["swashplate_lag"], std_errors["swashplate_lag"] = lag, lag_se
    return RunEstimate(values, std_errors, corr, n, n / len(dp), n_transient)


def _lag_estimate(
    D_p, omega_p, omega_m, dp, q_motor, steady, fs, compliance, tables, flows, settings
) -> tuple[float, float, int]:
    """``swashplate_lag`` [s], its standard error and the samples used (module docstring); NaN
    with too few samples where the command moves and the flows are read (``flows``: the steady
    fit's speed and Δp limits), or with the lag at an end of its search range.

    The lagged displacement is the command through the exact first-order lag (not its
    first-order expansion, which falls short when the lag is a good part of a ramp's length);
    ``τ`` minimises the squared flow residual over the samples where the command moves and the
    ``settings.after_s`` after them, where the displacement still catches up. Its standard error
    is that of the linearised fit (Gauss–Newton at the minimum, Newey–West).
    """
    width = max(1, int(round(settings.smooth_s * fs)))
    d_rate = _smoothed(np.gradient(D_p) * fs, width)
    dp_rate = _smoothed(np.gradient(dp) * fs, width)
    moving = np.abs(d_rate) > settings.min_disp_rate * float(tables.vp_disp[-1])
    after = max(1, int(round(settings.after_s * fs)))
    s = flows
    read = (
        (omega_p > s.min_omega_p)
        & (np.abs(omega_m) > s.min_omega_m)
        & (dp > s.dp_range[0])
        & (dp < s.dp_range[1])
    )
    mask = (np.convolve(moving, np.ones(after + 1), mode="full")[: len(moving)] > 0) & read
    n = int(mask.sum())
    if int((moving & read).sum()) < settings.min_samples:
        return math.nan, math.nan, n
    scale, leak = steady["eta_vp_scale"], steady["leakage_coeff"]
    demand = (q_motor + leak * dp + compliance * dp_rate)[mask]
    speed = omega_p[mask]

    def residual(tau: float) -> np.ndarray:
        lagged = first_order_lag(D_p, tau, fs)[mask]
        return demand - scale * lagged * speed * _eta_vp(tables, lagged, speed)

    best = minimize_scalar(
        lambda tau: float(np.sum(residual(tau) ** 2)),
        bounds=(0.0, settings.max_lag),
        method="bounded",
        options={"xatol": 1e-4},
    )
    tau = float(best.x)
    if not _LAG_EDGE < tau < settings.max_lag - _LAG_EDGE:
        return math.nan, math.nan, n
    h = 1e-3
    jac = (residual(max(tau - h, 0.0)) - residual(tau + h)) / (tau + h - max(tau - h, 0.0))
    window = max(1, int(round(settings.hac_window_s * fs)))
    return tau, _hac_std_error(jac, residual(tau), window), n


def _hac_std_error(x: np.ndarray, r: np.ndarray, window: int) -> float:
    """Standard error of a one-regressor least-squares coefficient with regressor ``x`` and
    residuals ``r``, heteroscedasticity- and autocorrelation-consistent (Newey–West, Bartlett
    weights over ``window`` lags): the residuals of filtered signals stay correlated over the
    filters' time scale, beyond what a lag-one correction describes."""
    u = x * r
    n = len(u)
    s = float(np.sum(u * u))
    for lag in range(1, min(window, n - 1) + 1):
        s += 2.0 * (1.0 - lag / (window + 1)) * float(np.sum(u[lag:] * u[:-lag]))
    xx = float(np.sum(x * x))
    if xx == 0.0:
        return math.nan
    return math.sqrt(max(s, 0.0) * n / max(n - 1, 1)) / xx


#: A lag this close to an end of its search range [s] is the search failing, not an estimate.
_LAG_EDGE = 1e-3


def first_order_lag(x: np.ndarray, tau: float, fs: float) -> np.ndarray:
    """``x`` [any unit] through a first-order lag of time constant ``tau`` [s] at ``fs`` [Hz],
    discretised exactly for a signal held over each sample, starting at rest at ``x[0]``;
    ``x`` itself for ``tau`` = 0."""
    if tau <= 0.0:
        return np.asarray(x, float)
    a = -math.expm1(-1.0 / (fs * tau))
    y, _ = lfilter([a], [1.0, a - 1.0], x, zi=[(1.0 - a) * x[0]])
    return y


def _eta_vp(tables: FlowTables, D_p, omega_p) -> np.ndarray:
    """The pump's volumetric efficiency (Table 6.1) at each sample."""
    return bilinear(tables.vp_disp, tables.vp_speed, tables.eta_vp, D_p, np.abs(omega_p))


def _eta_vm(tables: FlowTables, D_m, omega_m) -> np.ndarray:
    """The motor's volumetric efficiency (Table 6.2) at each sample."""
    return bilinear(tables.vm_disp, tables.vm_speed, tables.eta_vm, D_m, np.abs(omega_m))


@dataclass(frozen=True)
class Trend:
    """A weighted straight line through a parameter's series.

    Attributes
    ----------
    slope, slope_se : float
        Trend per week and its standard error [unit/week].
    intercept : float
        Value at week 0.
    change : float
        ``slope`` times the span of the series [unit].
    scatter : float
        Run-to-run scatter τ added to each run's standard error [unit].
    n : int
    """

    slope: float
    slope_se: float
    intercept: float
    change: float
    scatter: float
    n: int


def weighted_trend(weeks, values, std_errors) -> Trend:
    """Weighted least-squares line ``value = a + slope·week`` with weights ``1/(σᵢ² + τ²)``.

    ``τ`` (run-to-run scatter beyond each run's σ: another operating point, another gear,
    another day's sensors) is chosen so that the weighted residuals have χ²/(n−2) = 1
    (Paule-Mandel); it is 0 when the σs already explain the scatter. The slope's standard
    error is then that of the weighted fit. ``weeks`` [weeks]; at least three points.
    """
    t, y, s = (np.asarray(a, float) for a in (weeks, values, std_errors))
    n = len(t)
    if n < 3:
        raise ValueError(f"a trend needs at least 3 points, got {n}")
    tau2 = _paule_mandel(t, y, s**2)
    slope, se, intercept = _wls_line(t, y, 1.0 / (s**2 + tau2))
    return Trend(slope, se, intercept, slope * float(t.max() - t.min()), math.sqrt(tau2), n)


@dataclass(frozen=True)
class AlarmRule:
    """When a parameter's trend raises an alarm.

    A trend alarms when it goes the way wear goes (``direction``: a pump's efficiency only
    falls, its leakage only grows), ``|slope| > k_sigma · slope_se`` **and** ``|change over the
    span| > min_change[parameter]``. The first conditions ask that the drift is not what the
    scatter of the runs explains (the scatter of the machine's own runs, τ of
    :func:`weighted_trend`, sets that baseline, so an unworn machine with noisy runs does not
    alarm); one-sided, the rule alarms on half the scatter a two-sided one would, at no cost in
    detection. The last asks that it matters in practice: a slope resolved to many σ on many
    runs can still be too small to act on. A straight line is the model of the wear (slow,
    steady); a control chart on first weeks would need weeks of baseline that a machine
    joining the fleet worn does not have.

    ``since`` of an alarm is the earliest date whose runs up to it, with at least
    ``min_points``, already raise it.

    Attributes
    ----------
    k_sigma : float
    min_change : dict of str -> float
        Practical threshold per parameter (in its unit, over the series' span):
        ``eta_vp_scale`` 0.01 (1 % of the pump's flow), ``leakage_coeff`` 3e-12 m³/(s·Pa)
        (1.8 L/min at 100 bar), ``swashplate_lag`` 0.03 s (a pedal step's response visibly
        slower).
    direction : dict of str -> int
        The sign of a worn parameter's trend: -1 for ``eta_vp_scale``, +1 for ``leakage_coeff``
        and ``swashplate_lag``.
    min_points : int
    """

    k_sigma: float = 3.0
    min_change: dict[str, float] = field(
        default_factory=lambda: {
            "eta_vp_scale": 0.01,
            "leakage_coeff": 3.0e-12,
            "swashplate_lag": 0.03,
        }
    )
    direction: dict[str, int] = field(
        default_factory=lambda: {"eta_vp_scale": -1, "leakage_coeff": 1, "swashplate_lag": 1}
    )
    min_points: int = 4

    def fires(self, parameter: str, trend: Trend) -> bool:
        """Whether ``trend`` of ``parameter`` raises an alarm."""
        sign = self.direction[parameter]
        return (
            sign * trend.slope > self.k_sigma * trend.slope_se
            and sign * trend.change > self.min_change[parameter]
        )

    def describe(self) -> str:
        """The rule in one sentence, for reports."""
        changes = ", ".join(f"{k} {v:g}" for k, v in self.min_change.items())
        ways = ", ".join(f"{k} {'falls' if v < 0 else 'grows'}" for k, v in self.direction.items())
        return (
            f"weighted linear trend per week (weights 1/(sigma^2 + tau^2), tau the run-to-run "
            f"scatter): alarm when the trend goes the way wear goes ({ways}), |slope| > "
            f"{self.k_sigma:g} standard errors and |change over the span| > {changes}; since = "
            f"first date the runs up to it (at least {self.min_points}) raise it"
        )


def track_alarm(
    parameter: str, weeks, values, std_errors, rule: AlarmRule = AlarmRule()
) -> tuple[Trend | None, int | None]:
    """The trend of one parameter's series (sorted by time) and the index of the first point
    from which the rule fires (None: no alarm; the trend is None below ``rule.min_points``)."""
    t, y, s = (np.asarray(a, float) for a in (weeks, values, std_errors))
    if len(t) < rule.min_points:
        return None, None
    trend = weighted_trend(t, y, s)
    if not rule.fires(parameter, trend):
        return trend, None
    for k in range(rule.min_points, len(t) + 1):
        if rule.fires(parameter, weighted_trend(t[:k], y[:k], s[:k])):
            return trend, k - 1
    return trend, len(t) - 1


# --------------------------------------------------------------------------- helpers


def _smoothed(x: np.ndarray, width: int) -> np.ndarray:
    """Centred moving average over ``width`` samples (edges averaged over what is there)."""
    if width <= 1:
        return x
    kernel = np.ones(width)
    return np.convolve(x, kernel, "same") / np.convolve(np.ones_like(x), kernel, "same")


def _least_squares(X: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Ordinary least squares on column-scaled regressors; θ and its HC1 covariance, inflated
    for the residuals' lag-one autocorrelation."""
    scale = np.sqrt(np.mean(X**2, axis=0))
    scale[scale == 0] = 1.0
    Xs = X / scale
    theta_s, *_ = np.linalg.lstsq(Xs, y, rcond=None)
    r = y - Xs @ theta_s
    n, k = Xs.shape
    rho = float(np.clip(np.corrcoef(r[:-1], r[1:])[0, 1], 0.0, 0.99)) if n > 2 else 0.0
    # Heteroscedasticity-consistent (HC1) covariance: the noise of a flow grows with the flow.
    bread = np.linalg.pinv(Xs.T @ Xs)
    meat = (Xs * r[:, None] ** 2).T @ Xs * n / max(n - k, 1)
    cov_s = bread @ meat @ bread * (1.0 + rho) / (1.0 - rho)
    return theta_s / scale, cov_s / np.outer(scale, scale)


def _no_estimate(n: int, fraction: float) -> RunEstimate:
    nan = float("nan")
    return RunEstimate(
        values={k: nan for k in TRACKED},
        std_errors={k: nan for k in TRACKED},
        correlation=nan,
        n_steady=n,
        steady_fraction=fraction,
    )


def _wls_line(t: np.ndarray, y: np.ndarray, w: np.ndarray) -> tuple[float, float, float]:
    """Slope, its standard error and the intercept of the weighted line through ``(t, y)``."""
    tm = float(np.sum(w * t) / np.sum(w))
    ym = float(np.sum(w * y) / np.sum(w))
    sxx = float(np.sum(w * (t - tm) ** 2))
    if sxx <= 0:
        return 0.0, float("inf"), ym
    slope = float(np.sum(w * (t - tm) * (y - ym)) / sxx)
    return slope, math.sqrt(1.0 / sxx), ym - slope * tm


def _paule_mandel(t: np.ndarray, y: np.ndarray, var: np.ndarray) -> float:
    """τ² ≥ 0 with χ²/(n−2) = 1 for the weighted line (bisection on a log scale)."""
    dof = len(t) - 2

    def excess(tau2: float) -> float:
        w = 1.0 / (var + tau2)
        slope, _, intercept = _wls_line(t, y, w)
        return float(np.sum(w * (y - intercept - slope * t) ** 2)) / dof - 1.0

    if dof < 1 or excess(0.0) <= 0:
        return 0.0
    hi = float(np.var(y)) + float(np.max(var)) + 1e-300
    while excess(hi) > 0:
        hi *= 10.0
    lo = 0.0
    for _ in range(100):
        mid = 0.5 * (lo + hi) if lo == 0 else math.sqrt(lo * hi)
        lo, hi = (mid, hi) if excess(mid) > 0 else (lo, mid)
    return hi
