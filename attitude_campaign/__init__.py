"""Monte Carlo campaigns: dispersed trials of the attitude loop, controllers side by side,
on one machine or a Dask cluster (``attitude-campaign``, docs/campaigns.md).

Numerics: ``dispersions`` (distributions on scenario keys), ``trial`` (a trial's spec and
result, the scalar reference engine), ``batch`` and ``engine_kernel`` (the compiled ``core``
engine: one trial loop for every law); the controllers themselves (the paper's law, its
baselines ``known_inertia`` and ``nominal_inertia``, Basilisk's ``mrpFeedback``, a user's
law) are ``attitude_ctrl.registry``'s.
"""
