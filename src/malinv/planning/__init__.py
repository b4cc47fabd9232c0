"""Planning a test before firing: the Cramér-Rao bound, the error budget, the Monte Carlo.

- :mod:`.bounds`: the Cramér-Rao bound and the least-squares covariance for white or
  AR(1) camera noise;
- :mod:`.design`: ``malinv design``, precision, error budget, verdict, excursion;
- :mod:`.study`: ``malinv study``, the estimators by Monte Carlo through the batch layer.
"""
