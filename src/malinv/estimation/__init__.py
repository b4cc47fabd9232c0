"""Estimation: from a track to alpha, phase and spin with honest uncertainties.

The shared layer, which both estimators use through public names:

- :mod:`.problem`: the residuals and Jacobian of a track in the free parameters,
  their bounds, and the parameters resolved from the user's ``free`` and ``fixed``;
- :mod:`.search`: the global search from the data (spin scans, templates, basins),
  staged the same way for every estimator, and the trust test of a candidate;
- :mod:`.pipeline`: a track made ready for an estimator (:func:`~.pipeline.prepare`)
  and an estimate made into a result (:func:`~.pipeline.finish`: detection,
  identifiability, the load cell's noise);
- :mod:`.logs`: the measured thrust of a test-stand log;
- :mod:`.lsq`, :mod:`.uncertainty`, :mod:`.goodness`, :mod:`.detection`: the solver,
  the covariance, the goodness of fit and the calibrated detection;
- :mod:`.result`: what every estimator returns.

The estimators sit side by side on it: :mod:`.fitting` (least squares) and
:mod:`.filtering` with :mod:`.ukf` (the unscented Kalman filter). Neither imports
the other.
"""
