"""Presentation: text reports and figures of results.

- :mod:`.reports`: every text report (fit, filter, design, study, batch), in the
  manner of lmfit's ``fit_report``;
- :mod:`.plots`: matplotlib figures (Agg), written atomically.

Both read results by their documented fields and import no estimator, so a result's
``report()`` and ``plot()`` methods can call them.
"""
