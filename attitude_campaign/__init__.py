"""Monte Carlo campaigns: dispersed trials of the attitude loop, controllers side by side,
on one machine or a Dask cluster (``attitude-campaign``, docs/campaigns.md).

Numerics: ``dispersions`` (distributions on scenario keys), ``trial`` (a trial's spec and
result, the scalar reference engine), ``batch`` and ``engine_kernel`` (the compiled ``core``
engine), ``baselines`` (``known_inertia``, ``nominal_inertia`` and Basilisk's
``mrpFeedback`` law).
"""
