"""``softbody sweep``: the same scene run over a grid of parameter values, on every core or a Dask cluster.

``grid`` parses ``--vary`` and builds and validates every point's scene; ``point`` runs one point
with the core's ``Simulation`` and measures it (the only module that steps physics); ``executors``
send points to local worker processes or to Dask; ``runner`` ties them to the output folder
(``table``, ``manifest``, ``plots``).  The core knows nothing of any of this.
"""
