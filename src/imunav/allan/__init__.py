"""Allan deviation of IMU rate data, noise parameters with uncertainties, stationary checks.

Core (arrays in, records out; nothing here touches files):

* :func:`allan_deviation` -- the overlapping Allan deviation (NIST SP 1065 eq. 11) of rate
  samples (gyro rad/s, accel m/s^2, mag tesla), per column, at octave-spaced or chosen
  averaging times, computed from the cumulative sum (the "phase"), so each tau costs one
  fused compiled pass over the data (numba), never a Python loop over samples; gaps in
  the stamps split the data into pooled segments. Confidence intervals from chi-squared
  bounds with the equivalent degrees of freedom of NIST SP 1065 Table 5 (the "simple"
  EDF formulas for overlapping ADEV; Greenhall's algorithm on request) for the noise
  type identified at each tau by the lag-1 autocorrelation method (Riley & Greenhall
  2004).
* :func:`fit_noise` -- the IEEE Std 952 noise terms from the curve: a weighted
  non-negative least-squares fit of ``avar(tau) = 3 Q^2/tau^2 + N^2/tau + (2 ln 2/pi) B^2
  + K^2 tau/3 + R^2 tau^2/2`` with weights from the EDF (iteratively re-weighted with the
  model, so low points are not favoured). N is the value of the slope -1/2 line at
  tau = 1 s, K of the slope +1/2 line at tau = 3 s, B the flat part divided by 0.664.
* :func:`analyze_stationary` -- all of that for every axis of a stationary
  :class:`~imunav.model.ImuData`, with warnings (too short, the unit moved, NaN samples,
  gaps, rates already bias-compensated by the VN-100's filter).
* :func:`plan_recording` -- how long to record to measure each term to a given
  uncertainty.

Noise terms, units and their navigation consequences: :mod:`imunav.noise`.
"""

from __future__ import annotations

from ._analysis import (
    AllanAnalysis,
    analyze_stationary,
    join_imu,
)
from ._deviation import (
    BIAS_FACTOR,
    ONE_SIGMA,
    AllanResult,
    allan_deviation,
    tau_grid,
)
from ._edf import (
    edf_greenhall,
    edf_simple,
)
from ._fit import (
    NoiseParams,
    NoiseTerm,
    fit_noise,
)
from ._noise_id import (
    noise_id_lag1,
)
from ._plan import (
    RecordingPlan,
    plan_recording,
)
from ._plot import (
    plot_allan,
)
from ._stillness import (
    StillCheck,
    check_stationary,
)

__all__ = [
    "AllanResult",
    "allan_deviation",
    "tau_grid",
    "edf_simple",
    "edf_greenhall",
    "noise_id_lag1",
    "NoiseTerm",
    "NoiseParams",
    "fit_noise",
    "StillCheck",
    "check_stationary",
    "AllanAnalysis",
    "analyze_stationary",
    "join_imu",
    "RecordingPlan",
    "plan_recording",
    "plot_allan",
    "ONE_SIGMA",
    "BIAS_FACTOR",
]
