"""``softbody bench``: work-precision, stability and scaling measurements of the integrators.

Sections (each a module): ``work_precision`` (error against cost, with SciPy's ``solve_ivp``
as the yardstick), ``stability`` (largest stable dt by bisection against the predicted limit),
``scaling`` (ms per step and peak memory against particle count).  ``runner`` ties them to a
``BenchConfig`` and ``report`` writes report.md, CSVs and PNG plots.
"""
